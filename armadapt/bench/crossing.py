"""A shared benchmark scene: a particle cloud that crosses the panda's F->E motion."""

from __future__ import annotations

import numpy as np

from .._io import data_dir
from ..human.arm import ArmModel
from ..prediction import Prediction
from ..promp import ProMP
from ..robot import Robot


def load_motion():
    """The panda and the F->E ProMP of the pick-and-place scene."""
    robot = Robot.load("panda")
    promp = ProMP.load(data_dir("scenes") / "pick_place" / "F_to_E.promp.json")
    return robot, promp


def crossing_prediction(t0: float, hand_path, rng, n_particles: int = 50, n_steps: int = 20, dt: float = 0.05,
                        radius: float = 0.08, shoulder=None, arm: ArmModel | None = None) -> Prediction:
    """Particles of a hand that follows ``hand_path(t) -> (3,)`` (m), with a spread that
    grows with the forecast horizon (as a predictor's does): 1 cm now, plus 6 cm per
    second ahead. Each particle keeps its own offset direction, so particles are
    continuous trajectories, like a predictor's. With a ``shoulder`` (3,) each particle
    carries its forearm and upper arm by the arm model (the elbow estimated, its error
    widening the spheres), as a predictor's whole-arm forecast does."""
    times = t0 + dt * np.arange(1, n_steps + 1)
    centre = np.array([hand_path(t) for t in times])  # (S, 3)
    spread = 0.01 + 0.06 * (times - t0)
    offsets = rng.standard_normal((n_particles, 3))
    points = centre[:, None, :] + spread[:, None, None] * offsets[None, :, :]
    if shoulder is None:
        return Prediction(t0, times, points, radius)
    arm = arm or ArmModel()
    shoulders = arm.shoulder_for(np.asarray(shoulder, dtype=float), points)
    chain = arm.chain(shoulders, arm.elbow(shoulders, points), points)
    return Prediction(t0, times, chain, arm.radii(radius, arm.elbow_error(shoulder, centre[0])), arm.parts)


def crossing_scenes(promp, robot, n_scenes: int, seed: int = 0, shoulders: bool = False):
    """Hand paths ``t -> (3,)``: a person reaching across the mean end-effector path
    from their side (+x), perpendicular to it and 5-10 cm below it, to 8 cm beyond it
    and back, in 1.4 s, at about the time the robot passes there. The arm has to make
    room (over the hand, or by letting it pass) and can. With ``shoulders``, pairs
    ``(path, shoulder)``: the reaching arm's shoulder 30 cm behind the hand at rest and
    20 cm up, so that its forearm and upper arm cross the robot's path with the hand."""
    rng = np.random.default_rng(seed)
    z = np.linspace(0.0, 1.0, 60)
    ee = robot.tool_position(promp.mean(z))
    scenes = []
    for _ in range(n_scenes):
        k = int(rng.integers(18, 42))
        tangent = ee[k + 1] - ee[k - 1]
        across = np.array([tangent[1], -tangent[0], 0.0])
        across /= np.linalg.norm(across)
        if across[0] > 0:
            across = -across  # from the person's side toward the robot
        point = ee[k] + np.array([0.0, 0.0, -rng.uniform(0.05, 0.10)])
        meet = promp.duration * z[k] + rng.uniform(-0.3, 0.3)
        def path(t, p=point, d=across, tm=meet):
            return p + d * _reach(t - tm)

        shoulder = point - (0.45 + 0.30) * across + np.array([0.0, 0.0, 0.20])
        scenes.append((path, shoulder) if shoulders else path)
    return scenes


def _reach(dt: float, duration: float = 1.4, far: float = 0.45, past: float = 0.08) -> float:
    """Signed distance along the crossing direction: ``-far`` at rest, ``past`` at ``dt = 0``."""
    if abs(dt) >= duration / 2:
        return -far
    return -far + (far + past) * np.cos(np.pi * dt / duration) ** 2
