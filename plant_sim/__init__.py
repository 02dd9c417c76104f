"""Heavy-truck driveline plant simulator with physical backlash (evaluation bench for the ECU).

Pure model and fixed-step integrator (:mod:`plant_sim.model`, :mod:`plant_sim.plant`),
parameters (:mod:`plant_sim.params`), sensors, scenarios and an open-loop runner.
"""

from plant_sim.errors import ConfigError, PlantError
from plant_sim.params import TruckParams, load_truck
from plant_sim.plant import Plant, Truth
from plant_sim.scenario import Scenario, load_scenario
from plant_sim.sensors import Measurement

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
