"""Simulating the paper's shared-workspace study: ``simulate(scene, mode, seed)``.

First the robot-free phase (the paper's first mode): the simulated person does the
task ``learning_cycles`` times while a :class:`~armadapt.HumanPredictor` learns the
goals, dwell times and transitions. Then the shared phase at the control rate: the
person works on (a new stretch of their day: same habits, new randomness), the
:class:`~armadapt.Adapter` drives the robot through its task, the robot tracks the
commands exactly, and the person waits whenever the robot is within
``pause_distance`` of the goal they are about to reach for. Everything is recorded
into a :class:`~armadapt.sim.run.Run` with its metrics.
"""

from __future__ import annotations

import functools
import logging

import numpy as np

from .. import __version__, checks
from ..adapt.ssm import SpeedSeparationMonitor
from ..adapter import MODES, Adapter
from ..errors import InputError
from ..human.arm import ArmModel
from ..human.predictor import HumanPredictor
from ..output import limit_ratios
from ..robot import Robot
from ..scene import Scene, goal_option
from .human import HumanParams, SimulatedHuman
from .metrics import run_metrics
from .people import person_params
from .run import FORMAT_NAME, FORMAT_VERSION, Run

log = logging.getLogger(__name__)

PREDICTION_STEPS = slice(None, None, 2)  # every 2nd forecast step is recorded
PREDICTION_PARTICLES = 25  # and the first 25 particles
ARM_PARTICLES = 10  # of a whole-arm forecast: the first 10 particles' every sphere
NEAR = 0.3  # m: closer than this (capsules), separations are measured on the meshes


@functools.lru_cache(maxsize=8)
def _robot(name: str) -> Robot:
    return Robot.load(name)


def human_params(scene: Scene) -> HumanParams:
    """The simulated person of ``scene``: its ``[human]`` values, as the person type it
    names (``human.person``, :mod:`armadapt.sim.people`) moves and reacts."""
    h = scene.human
    return person_params(h.person, _scene_person(h))


def _scene_person(h) -> HumanParams:
    return HumanParams(rate=h.rate, marker_noise=h.marker_noise, dropout=h.dropout, reach_base=h.reach_base,
                       reach_per_metre=h.reach_per_metre, dwell=dict(h.dwell), shoulder=h.shoulder,
                       upper_arm=h.upper_arm, forearm=h.forearm, upper_arm_radius=h.upper_arm_radius,
                       forearm_radius=h.forearm_radius, side=1.0 if h.side == "right" else -1.0, body=h.body,
                       half_shoulders=0.5 * h.shoulder_width, torso_length=h.torso_length,
                       torso_radius=h.torso_radius, neck=h.neck, head_radius=h.head_radius)


def predictor_arm(scene: Scene) -> ArmModel:
    """The predictor's own arm model for the scene's person: its default proportions, on
    the working arm's side (it does not know the simulated person's lengths)."""
    return ArmModel(side=1.0 if scene.human.side == "right" else -1.0)


@functools.lru_cache(maxsize=32)
def _learned(scene_path: str, seed: int) -> dict:
    scene = Scene.load(scene_path)
    return learn_human(scene, seed).to_dict()


def learn_human(scene: Scene, seed: int) -> HumanPredictor:
    """The robot-free phase: the person does the task ``learning_cycles`` times."""
    human = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=seed)
    predictor = HumanPredictor(seed=seed, arm=predictor_arm(scene), shoulder=scene.human.shoulder)
    dt = 1.0 / scene.simulation.control_rate
    k = 0
    while human.cycles_done < scene.simulation.learning_cycles:
        t = k * dt
        predictor.observe(t, human.observe(t))
        k += 1
    return predictor


def simulate(scene, mode: str = "spatial", seed: int = 0, *, shared_cycles: int | None = None,
             threaded: bool = False, max_time: float = 300.0) -> Run:
    """Run the scene in ``mode``; see the module docstring."""
    if mode not in MODES:
        raise InputError(f"mode must be one of {MODES}, got {mode!r}")
    seed = checks.integer(seed, "seed", low=0, high=2**32 - 1, owner="simulate")
    max_time = checks.duration(max_time, "max_time", positive=True, owner="simulate")
    if shared_cycles is not None:
        shared_cycles = checks.integer(shared_cycles, "shared_cycles", low=1, owner="simulate")
    scene = scene if isinstance(scene, Scene) else Scene.load(scene)
    cycles = scene.simulation.shared_cycles if shared_cycles is None else shared_cycles
    robot = _robot(scene.robot)
    mesh = robot.with_collision("mesh")
    motions = scene.load_motions()
    predictor = HumanPredictor.from_dict(_learned(str(scene.path), int(seed)), seed=seed)
    spec = scene.adapter
    obstacles = scene.robot_frame_obstacles() + scene.person_obstacles()
    adapter = Adapter(robot, motions, predictor, mode, dwell=scene.dwell, margin=spec.margin,
                      replan_period=spec.replan_period, horizon=spec.horizon, forecast_dt=spec.forecast_dt,
                      n_particles=spec.n_particles,
                      deformer_options={"time_budget": spec.time_budget,
                                        "goal_tolerance": goal_option(spec.goal_tolerance), "clock": "modelled"},
                      ssm=SpeedSeparationMonitor() if spec.ssm else None, threaded=threaded,
                      prediction_seed=seed, obstacles=obstacles)
    goals = scene.goals()
    state = {"q": motions[0].mean([0.0])[0]}

    def may_reach(goal: str, t: float) -> bool:
        clr = robot.capsule_clearance.nearest(state["q"][None], goals[goal][None], 0.0, 1, False)
        return clr.min >= scene.human.pause_distance

    human = SimulatedHuman(goals, scene.human.task, human_params(scene), rng=seed + 1_000_003,
                           may_reach=may_reach)
    rec = _Recorder(robot.nq, motions[0].n_weights)
    dt = 1.0 / scene.simulation.control_rate
    adapter.start(0.0, state["q"])
    recorded = None
    try:
        k = 0
        markers = scene.human.markers
        while human.cycles_done <= cycles and k * dt < max_time:
            t = (k + 1) * dt
            if human.has_arm:
                obs, elbow_obs, shoulder_obs = human.observe_arm(t)
                cmd = adapter.step(t, obs, elbow=elbow_obs if "elbow" in markers else None,
                                   shoulder=shoulder_obs if "shoulder" in markers else None)
            else:
                obs = human.observe(t)
                cmd = adapter.step(t, obs)
            state["q"] = cmd.q
            true_hand = human.position(t)
            to_hand = _separation(robot, mesh, cmd.q, true_hand[None], scene.human.hand_radius)
            arm = human.arm(t) if human.has_arm else None
            to_arm = _arm_separation(robot, mesh, cmd.q, arm, human.params) if arm is not None else np.inf
            to_arm = min(to_arm, _body_separation(robot, mesh, cmd.q, human.body(t, None if arm is None else arm[0])))
            rec.tick(t, cmd, true_hand, obs, min(to_hand, to_arm), to_hand, arm)
            if adapter.last_prediction is not None and adapter.last_prediction is not recorded:
                recorded = adapter.last_prediction
                rec.replan(t, recorded, adapter.weights, adapter.motion)
            k += 1
    finally:
        adapter.close()
    arrays = rec.arrays(predictor.goals)
    deviation_rms, deviation_ee = _deviation(robot, motions, arrays)
    t_end = arrays["t"][-1]
    waits = sum(min(s.t1, t_end) - s.t0 for s in human.segments if s.kind == "wait" and s.t0 < t_end)
    metrics = run_metrics(arrays["t"], arrays["qd"], arrays["separation"], arrays["hand"], spec.margin,
                          adapter.completed, waits, min(human.cycles_done, cycles), adapter.replan_times,
                          spec.replan_period, deviation_rms, deviation_ee, adapter.arrivals)
    metrics.update({f"{name}_ratio": value for name, value in limit_ratios(robot, arrays["q"], dt).items()})
    metrics["min_separation_hand"] = float(arrays["separation_hand"].min())
    metrics["contacts_hand"] = int(np.sum((arrays["separation_hand"][1:] <= 0) & (arrays["separation_hand"][:-1] > 0)))
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "armadapt_version": __version__,
        "scene": str(scene.path),
        "scene_name": scene.name,
        "mode": mode,
        "seed": int(seed),
        "robot": scene.robot,
        "motion_files": [str(scene.motion_files[name]) for name in scene.sequence],
        "margin": spec.margin,
        "hand_radius": scene.human.hand_radius,
        "forearm_radius": scene.human.forearm_radius,
        "upper_arm_radius": scene.human.upper_arm_radius,
        "forecast_radius": float(predictor.params.hand_radius),
        "forecast_radii": rec.forecast_radii,
        "obstacles": [o.record() for o in obstacles],  # the cell's and the person's seated body
        "status_names": rec.status_names,
        "stations": {k: v.tolist() for k, v in scene.stations.items()},
        "metrics": metrics,
    }
    log.info("%s seed %d: %.1f s simulated, %d robot motions, min separation %.3f m, %.2f s in the margin",
             mode, seed, float(arrays["t"][-1]), metrics["robot_motions"], metrics["min_separation"],
             metrics["time_in_margin"])
    return Run(header, arrays)


def _separation(robot, mesh, q, centres, radii) -> float:
    """Smallest distance of any link to spheres (the hand; the arm densely): meshes when
    near, else capsules (a lower bound that is already farther than ``NEAR``)."""
    near = robot.capsule_clearance.nearest(q[None], centres, radii, 1, False).min
    if near > NEAR:
        return float(near)
    return float(mesh.clearance(q, centres, radii).min)


def _arm_separation(robot, mesh, q, arm, params) -> float:
    """Smallest distance of any link to the person's forearm and upper arm capsules:
    the meshes (Coal) when the capsule model says they are near."""
    shoulder, elbow, wrist = arm
    best = np.inf
    for a, b, r in ((wrist, elbow, params.forearm_radius), (elbow, shoulder, params.upper_arm_radius)):
        near = robot.capsule_distance(q, a, b, r)
        best = min(best, near if near > NEAR else mesh.capsule_distance(q, a, b, r, activation=NEAR))
    return float(best)


def _body_separation(robot, mesh, q, body) -> float:
    """Smallest distance of any link to the person's torso capsule and head ball (inf
    without them): the meshes when the capsule model says they are near."""
    if body is None:
        return np.inf
    (bottom, top, torso_r), (head, head_r) = body
    best = np.inf
    for a, b, r in ((bottom, top, torso_r), (head, head, head_r)):
        near = robot.capsule_distance(q, a, b, r)
        best = min(best, near if near > NEAR else mesh.capsule_distance(q, a, b, r, activation=NEAR))
    return float(best)


def _deviation(robot, motions, arrays) -> tuple[float, float]:
    """RMS joint deviation from each motion's mean at the same phase (moving samples),
    and the largest tool-position deviation."""
    moving = np.max(np.abs(arrays["qd"]), axis=1) > 1e-3
    if not np.any(moving):
        return 0.0, 0.0
    q, phase, motion = arrays["q"][moving], arrays["phase"][moving], arrays["motion"][moving]
    mean = np.array([motions[m].mean([z])[0] for m, z in zip(motion, phase, strict=True)])
    rms = float(np.sqrt(np.mean((q - mean) ** 2)))
    pick = np.linspace(0, len(q) - 1, min(len(q), 200)).astype(int)
    ee = np.linalg.norm(robot.tool_position(q[pick]) - robot.tool_position(mean[pick]), axis=1)
    return rms, float(ee.max())


class _Recorder:
    """Collects the time series and the replans of a run."""

    def __init__(self, nq: int, n_weights: int):
        self.rows: dict[str, list] = {k: [] for k in ("t", "q", "qd", "phase", "motion", "status", "hand",
                                                       "hand_obs", "separation", "separation_hand", "elbow",
                                                       "shoulder")}
        self.replans: dict[str, list] = {k: [] for k in ("replan_t", "prediction_points", "plan_weights",
                                                          "plan_motion")}
        self.status_names: list[str] = []
        self.forecast_radii: list[float] = []  # of the recorded spheres of one particle (hand first)
        self.nq, self.n_weights = nq, n_weights

    def tick(self, t, cmd, hand, obs, separation, separation_hand, arm) -> None:
        word = cmd.status.split(";")[0]
        if word not in self.status_names:
            self.status_names.append(word)
        r = self.rows
        r["t"].append(t)
        r["q"].append(cmd.q)
        r["qd"].append(cmd.qd)
        r["phase"].append(cmd.phase)
        r["motion"].append(cmd.motion)
        r["status"].append(self.status_names.index(word))
        r["hand"].append(hand)
        r["hand_obs"].append(obs)
        r["separation"].append(separation)
        r["separation_hand"].append(separation_hand)
        r["elbow"].append(np.full(3, np.nan) if arm is None else arm[1])
        r["shoulder"].append(np.full(3, np.nan) if arm is None else arm[0])

    def replan(self, t, prediction, weights, motion) -> None:
        """A plan taken over at time ``t``, with the forecast it was planned against."""
        count = PREDICTION_PARTICLES if prediction.n_parts == 1 else ARM_PARTICLES
        pts = prediction.points[PREDICTION_STEPS, :count]  # every sphere of the arm
        pts = pts.reshape(pts.shape[0], -1, 3)
        self.forecast_radii = [float(r) for r in prediction.radii]
        self.replans["replan_t"].append(t)
        self.replans["prediction_points"].append(pts.astype(np.float32))
        self.replans["plan_weights"].append(np.asarray(weights, dtype=float))
        self.replans["plan_motion"].append(motion)

    def arrays(self, goals) -> dict:
        out = {k: np.array(v) for k, v in self.rows.items()}
        out["motion"] = out["motion"].astype(np.int16)
        out["status"] = out["status"].astype(np.int16)
        for k, v in self.replans.items():
            out[k] = np.array(v)
        if not len(out["replan_t"]):
            out["prediction_points"] = np.zeros((0, 0, 0, 3), dtype=np.float32)
            out["plan_weights"] = np.zeros((0, self.n_weights))
            out["plan_motion"] = np.zeros(0, dtype=np.int16)
        out["goals"] = np.asarray(goals, dtype=float).reshape(-1, 3)
        return out
