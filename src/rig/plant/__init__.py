"""The hydraulic actuator plant: parameter sets (TOML package data or a user's file) and the
RK4-integrated model of the paper's eqs (1)-(4), corrected, with optional bench non-idealities."""

from rig.plant.loader import load_plant, load_plant_file, shipped_plants
from rig.plant.model import Plant
from rig.plant.params import PlantConfigError, PlantParams

__all__ = ["Plant", "PlantConfigError", "PlantParams", "load_plant", "load_plant_file",
           "shipped_plants"]
