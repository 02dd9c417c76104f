"""Backlash-aware clutch torque ECU core (pure: no bus, no clock).

Public API::

    from ecu import Ecu, EcuInputs, EcuOutputs, load_params
    ecu = Ecu(load_params())            # bundled calibration, ecu/data/ecu_default.toml
    out = ecu.step(EcuInputs(...), cycle)

See docs/ecu.md (modules, modes, calibration) and docs/observer-model.md.

The names below load on first use (PEP 562), so a process that needs only a light
submodule (``ecu.shell``'s frame parsing, ``ecu.signals``) does not import the core and
with it filterpy and scipy.stats. That import is most of a process's start-up: ~1.5 s
natively, and 50-90 s in the software-emulated SocketCAN guest (docs/socketcan-guest.md),
where the orchestrators (pytest, ``hil rehearse``) never step an ECU themselves.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from ecu.core import Ecu
    from ecu.errors import ConfigError, EcuError
    from ecu.evaluation import Evaluation, OracleFeed
    from ecu.params import EcuParams, load_params
    from ecu.signals import ControllerMode, EcuInputs, EcuOutputs, Fault, RequestMode

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "ConfigError": "ecu.errors",
    "ControllerMode": "ecu.signals",
    "Ecu": "ecu.core",
    "EcuError": "ecu.errors",
    "EcuInputs": "ecu.signals",
    "EcuOutputs": "ecu.signals",
    "EcuParams": "ecu.params",
    "Evaluation": "ecu.evaluation",
    "Fault": "ecu.signals",
    "OracleFeed": "ecu.evaluation",
    "RequestMode": "ecu.signals",
    "load_params": "ecu.params",
}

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


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'ecu' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value  # later lookups are plain module attributes
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
