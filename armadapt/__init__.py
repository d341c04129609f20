"""armadapt: a robot arm's taught motions (joint-space ProMPs) that adapt online to a person.

The public names are re-exported here and imported on first use (PEP 562), so that
``import armadapt`` and ``armadapt --help`` do not pay for Pinocchio, SciPy and the
compiled kernels; see docs/architecture.md for the contract.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

__version__ = "0.1.0"

_EXPORTS = {
    "Adapter": ".adapter",
    "ArmadaptError": ".errors",
    "Command": ".adapter",
    "Clearance": ".clearance",
    "Deformation": ".adapt.spatial",
    "Demo": ".demos",
    "HumanPredictor": ".human.predictor",
    "Obstacle": ".obstacle",
    "Prediction": ".prediction",
    "ProMP": ".promp",
    "RBFBasis": ".basis",
    "Robot": ".robot",
    "Run": ".sim.run",
    "Scene": ".scene",
    "SpatialDeformer": ".adapt.spatial",
    "TemporalScaler": ".adapt.temporal",
    "TrajectoryClearance": ".clearance",
    "load_demos": ".demos",
    "simulate": ".sim.runner",
}

__all__ = sorted(_EXPORTS) + ["__version__"]


def __getattr__(name: str):
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'armadapt' has no attribute {name!r}")
    value = getattr(importlib.import_module(module, __name__), name)
    globals()[name] = value  # later lookups skip this function
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_EXPORTS))


if TYPE_CHECKING:  # what type checkers and IDEs see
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
    from .scene import Scene
    from .sim.run import Run
    from .sim.runner import simulate
