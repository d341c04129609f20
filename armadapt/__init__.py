"""armadapt: a robot arm's taught motions (joint-space ProMPs) that adapt online to a person.

The public names are re-exported here; see DESIGN.md for the contract.
"""

from __future__ import annotations

__version__ = "0.1.0"

from .adapt.spatial import Deformation, SpatialDeformer
from .adapt.temporal import TemporalScaler
from .adapter import Adapter, Command
from .basis import RBFBasis
from .clearance import Clearance, TrajectoryClearance
from .demos import Demo, load_demos
from .errors import ArmadaptError
from .human.predictor import HumanPredictor
from .obstacle import Obstacle
from .prediction import Prediction
from .promp import ProMP
from .robot import Robot

__all__ = [
    "Adapter",
    "ArmadaptError",
    "Command",
    "Deformation",
    "SpatialDeformer",
    "TemporalScaler",
    "Clearance",
    "Demo",
    "HumanPredictor",
    "Obstacle",
    "Prediction",
    "ProMP",
    "RBFBasis",
    "Robot",
    "TrajectoryClearance",
    "__version__",
    "load_demos",
]
