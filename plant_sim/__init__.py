"""Heavy-truck driveline plant simulator with physical backlash (evaluation bench for the ECU).

Pure model and fixed-step integrator (:mod:`plant_sim.model`, :mod:`plant_sim.plant`),
parameters (:mod:`plant_sim.params`), sensors, scenarios and an open-loop runner.

The names below load on first use (PEP 562), as in :mod:`ecu`: a process that needs only
``plant_sim.errors`` or ``plant_sim.params`` (the ``hil`` orchestrators) does not import
the model and with it scipy.linalg.
"""

from __future__ import annotations

from importlib import import_module
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from plant_sim.errors import ConfigError, PlantError
    from plant_sim.params import TruckParams, load_truck
    from plant_sim.plant import Plant, Truth
    from plant_sim.scenario import Scenario, load_scenario
    from plant_sim.sensors import Measurement

#: Public name -> the submodule that defines it.
_EXPORTS = {
    "ConfigError": "plant_sim.errors",
    "Measurement": "plant_sim.sensors",
    "Plant": "plant_sim.plant",
    "PlantError": "plant_sim.errors",
    "Scenario": "plant_sim.scenario",
    "TruckParams": "plant_sim.params",
    "Truth": "plant_sim.plant",
    "load_scenario": "plant_sim.scenario",
    "load_truck": "plant_sim.params",
}

__all__ = [
    "ConfigError",
    "Measurement",
    "Plant",
    "PlantError",
    "Scenario",
    "TruckParams",
    "Truth",
    "load_scenario",
    "load_truck",
]


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'plant_sim' has no attribute {name!r}")
    value = getattr(import_module(module), name)
    globals()[name] = value  # later lookups are plain module attributes
    return value


def __dir__() -> list[str]:
    return sorted({*globals(), *_EXPORTS})
