"""Backlash-aware clutch torque ECU core (pure: no bus, no clock).

Public API::

    from ecu import Ecu, EcuInputs, EcuOutputs, load_params
    ecu = Ecu(load_params())            # bundled calibration, ecu/data/ecu_default.toml
    out = ecu.step(EcuInputs(...), cycle)

See docs/ecu.md (modules, modes, calibration) and docs/observer-model.md.
"""

from ecu.core import Ecu
from ecu.errors import ConfigError, EcuError
from ecu.evaluation import Evaluation, OracleFeed
from ecu.params import EcuParams, load_params
from ecu.signals import ControllerMode, EcuInputs, EcuOutputs, Fault, RequestMode

__all__ = [
    "ConfigError",
    "ControllerMode",
    "Ecu",
    "EcuError",
    "EcuInputs",
    "EcuOutputs",
    "EcuParams",
    "Evaluation",
    "Fault",
    "OracleFeed",
    "RequestMode",
    "load_params",
]
