"""Scene files: a shared workspace, the robot's task and the person's task.

A scene TOML (see ``scenes/pick_place.toml``) places the stations and the robot base,
names the robot (a shipped name, a robot TOML file or a URDF) and the ProMP files of its
motions (files relative to the scene file), sets the simulated person's parameters
(task, timing, noise, dropouts, how close the robot may come to their goal before they
wait) and the adapter's. Loading checks every field and says which one is wrong, in
which file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import checks
from ._io import data_dir, did_you_mean, read_toml
from .errors import ArmadaptError, InputError, SceneError
from .obstacle import Obstacle
from .promp import ProMP


@dataclass(frozen=True)
class HumanSpec:
    task: tuple[tuple[str, ...], ...]
    rate: float = 100.0
    marker_noise: float = 0.005
    dropout: float = 0.02
    reach_base: float = 0.55
    reach_per_metre: float = 1.0
    hand_radius: float = 0.06
    pause_distance: float = 0.20
    dwell: dict = field(default_factory=dict)
    # the working arm (world frame); without a shoulder the person is a hand alone
    shoulder: tuple[float, float, float] | None = None  # m, seated upright
    side: str = "right"  # which arm works
    upper_arm: float = 0.32  # m, shoulder to elbow (the simulated person's)
    forearm: float = 0.26  # m, elbow to wrist
    upper_arm_radius: float = 0.055  # m
    forearm_radius: float = 0.04  # m
    markers: tuple[str, ...] = ("wrist",)  # tracked: "wrist", and "elbow", "shoulder"
    person: str = "default"  # the simulated person's type (armadapt.sim.people.PERSON_TYPES)
    # the seated body (with a shoulder): a torso capsule below the neck and a head ball
    body: bool = True
    shoulder_width: float = 0.36  # m, shoulder to shoulder
    torso_length: float = 0.45  # m, neck to seat along the torso's axis
    torso_radius: float = 0.16  # m
    neck: float = 0.25  # m, from the torso's top to the head's centre
    head_radius: float = 0.11  # m


@dataclass(frozen=True)
class AdapterSpec:
    margin: float = 0.10
    replan_period: float = 0.05
    horizon: float = 1.5
    forecast_dt: float = 0.05
    n_particles: int = 50
    time_budget: float = 0.01
    ssm: bool = True
    # where a deformed motion must end: "demonstrated" (within the demonstrations' spread,
    # at most 1 cm at the tool), a tolerance in rad for every joint, or "free" (the paper's)
    goal_tolerance: float | str = "demonstrated"


@dataclass(frozen=True)
class SimulationSpec:
    control_rate: float = 100.0
    learning_cycles: int = 10
    shared_cycles: int = 6


@dataclass(frozen=True)
class Scene:
    """A loaded, validated scene (positions in m, times in s)."""

    path: Path
    name: str
    description: str
    robot: str
    base_position: np.ndarray
    base_yaw: float
    stations: dict
    motion_files: dict
    sequence: tuple[str, ...]
    dwell: tuple[float, ...]
    human: HumanSpec
    adapter: AdapterSpec
    simulation: SimulationSpec
    obstacles: tuple = ()  # armadapt.Obstacle: the cell's static shapes (world frame)

    @classmethod
    def load(cls, path) -> Scene:
        """Read ``path`` (or a shipped scene name such as ``"pick_place"``)."""
        path = Path(path)
        if not path.exists() and path.suffix != ".toml":
            shipped = data_dir("scenes") / f"{path}.toml"
            if shipped.exists():
                path = shipped
        if not path.exists() and not path.is_absolute():
            shipped = data_dir("scenes") / path.name
            if shipped.exists():
                path = shipped
        doc = read_toml(path, SceneError, "scene")
        return _parse(path, doc)

    @classmethod
    def from_dict(cls, doc: dict, path) -> Scene:
        """A scene from its parsed TOML document ``doc``, as if read from ``path`` (whose
        folder relative motion files are resolved against), validated like a file."""
        return _parse(Path(path), doc)

    def load_motions(self) -> list[ProMP]:
        """The ProMPs of ``sequence``, in order."""
        out = []
        for name in self.sequence:
            file = self.motion_files[name]
            try:
                out.append(ProMP.load(file))
            except ArmadaptError as exc:
                raise SceneError(f"{self.path}: robot_motions.{name}: {exc}") from None
        return out

    def to_robot_frame(self, points) -> np.ndarray:
        """World points (..., 3) in the robot base frame."""
        c, s = math.cos(self.base_yaw), math.sin(self.base_yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return (np.asarray(points, dtype=float) - self.base_position) @ rot

    def robot_frame_obstacles(self) -> tuple:
        """The scene's obstacles (given in the world frame) in the robot base frame."""
        c, s = math.cos(self.base_yaw), math.sin(self.base_yaw)
        rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        return tuple(Obstacle(o.kind, o.size, rot.T @ o.rotation, self.to_robot_frame(o.position), o.name, o.margin,
                              o.exempt_at_ends) for o in self.obstacles)

    def person_body(self) -> dict | None:
        """The seated person's torso and head (world frame, m), or None without a
        shoulder (or with ``human.body = false``): ``torso`` (bottom, top) of a capsule of
        ``torso_radius`` whose top is the neck, half the shoulder width from the working
        shoulder toward the body's middle; ``head``, a ball of ``head_radius``, ``neck``
        above it. The person faces the robot base (horizontally)."""
        h = self.human
        if h.shoulder is None or not h.body:
            return None
        shoulder = np.asarray(h.shoulder, dtype=float)
        facing = np.array([self.base_position[0] - shoulder[0], self.base_position[1] - shoulder[1], 0.0])
        if np.linalg.norm(facing) < 1e-9:
            facing = np.array([-1.0, 0.0, 0.0])
        facing /= np.linalg.norm(facing)
        right = np.array([facing[1], -facing[0], 0.0])  # facing x up
        side = 1.0 if h.side == "right" else -1.0
        up = np.array([0.0, 0.0, 1.0])
        top = shoulder - side * 0.5 * h.shoulder_width * right
        return {"torso": (top - h.torso_length * up, top), "torso_radius": h.torso_radius,
                "head": top + h.neck * up, "head_radius": h.head_radius}

    def person_obstacles(self) -> tuple:
        """The person's torso and head (:meth:`person_body`) as obstacles in the robot base
        frame that every link keeps the adapter's ``margin`` from, with no exemption at a
        motion's ends (empty without a body)."""
        body = self.person_body()
        if body is None:
            return ()
        bottom, top = self.to_robot_frame(body["torso"][0]), self.to_robot_frame(body["torso"][1])
        margin = self.adapter.margin
        torso = Obstacle.capsule_between(bottom, top, body["torso_radius"], "person torso")
        head = Obstacle.sphere(body["head_radius"], self.to_robot_frame(body["head"]), "person head")
        return torso.with_margin(margin, exempt_at_ends=False), head.with_margin(margin, exempt_at_ends=False)

    def goals(self) -> dict:
        """The stations the person's task visits, in the robot base frame."""
        used = {g for step in self.human.task for g in step}
        return {k: self.to_robot_frame(v) for k, v in self.stations.items() if k in used}


_TOP = {"name", "description", "robot", "robot_base", "stations", "robot_motions", "robot_task", "human", "adapter",
        "simulation", "obstacles"}


def _parse(path: Path, doc: dict) -> Scene:
    def fail(msg: str):
        raise SceneError(f"{path}: {msg}")

    unknown = sorted(set(doc) - _TOP)
    if unknown:
        fail(f"unknown key {unknown[0]!r}{did_you_mean(unknown[0], _TOP)} (known: {', '.join(sorted(_TOP))})")
    for key in ("robot", "stations", "robot_motions", "robot_task", "human"):
        if key not in doc:
            fail(f"missing [{key}]" if key != "robot" else
                 "missing 'robot' (a shipped robot name, a robot TOML file or a URDF)")
    stations = {}
    if not isinstance(doc["stations"], dict) or not doc["stations"]:
        fail("[stations] must map names to [x, y, z] positions")
    for name, value in doc["stations"].items():
        stations[name] = _vector(value, f"stations.{name}", fail)
    base = doc.get("robot_base", {})
    base_position = _vector(base.get("position", [0.0, 0.0, 0.0]), "robot_base.position", fail)
    base_yaw = _number(base.get("yaw", 0.0), "robot_base.yaw", fail)
    if abs(base_yaw) > 2 * math.pi:
        fail(f"robot_base.yaw must be in [-2 pi, 2 pi] rad, got {base_yaw!r}")
    for key in ("name", "description"):
        if key in doc and not isinstance(doc[key], str):
            fail(f"{key} must be a string, got {doc[key]!r}")
    motions = doc["robot_motions"]
    if not isinstance(motions, dict) or not motions:
        fail("[robot_motions] must map motion names to ProMP files")
    motion_files = {}
    for name, file in motions.items():
        if not isinstance(file, str):
            fail(f"robot_motions.{name} must be a file name")
        full = (path.parent / file).resolve()
        if not full.exists():
            fail(f"robot_motions.{name}: ProMP file {file} not found (looked in {path.parent})")
        motion_files[name] = full
    task = doc["robot_task"]
    sequence = task.get("sequence")
    if not isinstance(sequence, list) or not sequence or not all(isinstance(s, str) for s in sequence):
        fail("robot_task.sequence must be a list of motion names")
    for name in sequence:
        if name not in motion_files:
            fail(f"robot_task.sequence: unknown motion {name!r} (motions: {', '.join(motion_files)})")
    dwell = task.get("dwell", [0.0] * len(sequence))
    if not isinstance(dwell, list) or len(dwell) != len(sequence):
        fail(f"robot_task.dwell must list one dwell time per motion ({len(sequence)})")
    dwell = tuple(_number(d, "robot_task.dwell", fail, minimum=0.0) for d in dwell)
    if any(d > checks.TIME_MAX for d in dwell):
        fail(f"robot_task.dwell must be at most {checks.TIME_MAX:g} s, got {list(dwell)}")
    human = _human(doc["human"], stations, fail)
    adapter = _section(doc.get("adapter", {}), AdapterSpec, "adapter", fail)
    simulation = _section(doc.get("simulation", {}), SimulationSpec, "simulation", fail)
    robot = doc["robot"]
    if not isinstance(robot, str):
        fail("robot must be a shipped robot name (e.g. 'panda'), a robot TOML file or a URDF")
    if robot.endswith((".toml", ".urdf")) and not robot.startswith("package://"):
        # a robot file, relative to the scene file as its motions are
        full = (path.parent / robot).resolve()
        if not full.exists():
            fail(f"robot: robot file {robot} not found (looked in {path.parent})")
        robot = str(full)
    elif not robot.endswith(".urdf"):  # a package:// URDF is looked up when the robot loads
        shipped = sorted(p.stem for p in data_dir("robots").glob("*.toml"))
        if robot not in shipped:
            fail(f"robot: unknown robot {robot!r}{did_you_mean(robot, shipped)} (shipped robots: "
                 f"{', '.join(shipped)}; or a robot TOML or URDF file)")
    obstacles = doc.get("obstacles", [])
    if not isinstance(obstacles, list):
        fail("obstacles must be a list of [[obstacles]] tables")
    try:
        obstacles = tuple(Obstacle.from_dict(o, f"obstacles[{k}]") for k, o in enumerate(obstacles))
    except InputError as exc:
        fail(str(exc))
    return Scene(path, str(doc.get("name", path.stem)), str(doc.get("description", "")), robot, base_position,
                 base_yaw, stations, motion_files, tuple(sequence), dwell, human, adapter, simulation, obstacles)


def shipped_scenes() -> list[tuple[str, str, Path]]:
    """(name, description, file) of every scene that ships with armadapt."""
    out = []
    for path in sorted(data_dir("scenes").glob("*.toml")):
        scene = Scene.load(path)
        out.append((scene.name, scene.description, path))
    return out


def copy_scene(name: str, folder) -> Path:
    """Copy the shipped scene ``name`` (its TOML file and the folder of the same name
    with its demonstrations and ProMP files) into ``folder``; returns the copied scene
    file, checked to load. An existing file of the same name is not overwritten."""
    import shutil

    source = data_dir("scenes") / f"{name}.toml"
    if not source.exists():
        names = ", ".join(n for n, _, _ in shipped_scenes())
        raise SceneError(f"no shipped scene {name!r}{did_you_mean(name, names.split(', '))} (shipped: {names})")
    folder = Path(folder)
    target = folder / source.name
    extra = source.with_suffix("")
    for path in (target, folder / extra.name):
        if path.exists():
            raise SceneError(f"{path}: exists already; copy into another folder")
    folder.mkdir(parents=True, exist_ok=True)
    if extra.is_dir():
        shutil.copytree(extra, folder / extra.name)
    shutil.copy2(source, target)
    Scene.load(target)
    return target


def _human(doc, stations, fail) -> HumanSpec:
    if not isinstance(doc, dict):
        fail("[human] must be a table")
    task = doc.get("task")
    if not isinstance(task, list) or not task or not all(isinstance(step, list) and step for step in task):
        fail("human.task must be a list of steps, each a non-empty list of station names")
    for step in task:
        for goal in step:
            if not isinstance(goal, str) or goal not in stations:
                fail(f"human.task: unknown station {goal!r} (stations: {', '.join(stations)})")
    dwell = doc.get("dwell", {})
    if not isinstance(dwell, dict):
        fail("[human.dwell] must map station names to mean dwell times")
    for goal, value in dwell.items():
        if goal not in stations:
            fail(f"human.dwell: unknown station {goal!r}")
        if _number(value, f"human.dwell.{goal}", fail, minimum=0.0) > checks.TIME_MAX:
            fail(f"human.dwell.{goal} must be at most {checks.TIME_MAX:g} s, got {value!r}")
    extra = {"task": tuple(tuple(s) for s in task), "dwell": {k: float(v) for k, v in dwell.items()}}
    if "shoulder" in doc:
        extra["shoulder"] = tuple(float(v) for v in _vector(doc["shoulder"], "human.shoulder", fail))
    side = doc.get("side", "right")
    if side not in ("right", "left"):
        fail(f"human.side must be \"right\" or \"left\", got {side!r}")
    extra["side"] = side
    markers = doc.get("markers", ["wrist"])
    if (not isinstance(markers, list) or "wrist" not in markers
            or not set(markers) <= {"wrist", "elbow", "shoulder"} or len(set(markers)) != len(markers)):
        fail(f"human.markers must list \"wrist\" and optionally \"elbow\" and \"shoulder\", got {markers!r}")
    if set(markers) - {"wrist"} and "shoulder" not in extra:
        fail("human.markers: tracking the elbow or shoulder needs human.shoulder (where the person sits)")
    extra["markers"] = tuple(markers)
    from .sim.people import PERSON_TYPES

    person = doc.get("person", "default")
    if person not in PERSON_TYPES:
        fail(f"human.person must be one of {', '.join(PERSON_TYPES)}, got {person!r}"
             f"{did_you_mean(str(person), PERSON_TYPES)}")
    extra["person"] = person
    rest = {k: v for k, v in doc.items() if k not in ("task", "dwell", "shoulder", "side", "markers", "person")}
    spec = _section(rest, HumanSpec, "human", fail, extra=extra)
    if not 0.0 <= spec.dropout < 1.0:
        fail(f"human.dropout must be in [0, 1), got {spec.dropout}")
    return spec


def _section(doc, cls, name, fail, extra=None):
    if not isinstance(doc, dict):
        fail(f"[{name}] must be a table")
    fields = {f.name: f for f in cls.__dataclass_fields__.values()}
    values = dict(extra or {})
    for key, value in doc.items():
        if key not in fields or key in values:
            known = [k for k in fields if k not in (extra or {})]
            fail(f"{name}.{key}: unknown key{did_you_mean(key, fields)} (known: {', '.join(known)})")
        default = fields[key].default
        if key == "goal_tolerance":
            values[key] = _goal_tolerance(value, f"{name}.{key}", fail)
            continue
        if isinstance(default, bool):
            if not isinstance(value, bool):
                fail(f"{name}.{key} must be true or false, got {value!r}")
        elif isinstance(default, int):
            least = 0 if key == "learning_cycles" else 1
            if isinstance(value, bool) or not isinstance(value, int) or value < least:
                fail(f"{name}.{key} must be a whole number >= {least}, got {value!r}")
        else:
            value = _number(value, f"{name}.{key}", fail, minimum=0.0)
            if value <= 0 and key not in ("dropout", "marker_noise"):
                fail(f"{name}.{key} must be positive, got {value}")
        if not isinstance(value, bool) and isinstance(value, int | float):
            most, unit = _MAXIMA.get(key, (checks.DISTANCE_MAX, "m"))
            if value > most:
                fail(f"{name}.{key} must be at most {most:g}{' ' + unit if unit else ''}, got {value!r}")
        values[key] = value
    return cls(**values)


# the largest value a scene field may take (and its unit); fields not named here are
# lengths in m, at most checks.DISTANCE_MAX
_MAXIMA = {
    "rate": (10_000.0, "Hz"), "control_rate": (10_000.0, "Hz"), "reach_base": (3600.0, "s"),
    "reach_per_metre": (3600.0, "s/m"), "replan_period": (60.0, "s"), "horizon": (60.0, "s"),
    "forecast_dt": (60.0, "s"), "time_budget": (3600.0, "s"), "n_particles": (100_000, ""),
    "learning_cycles": (checks.COUNT_MAX, ""), "shared_cycles": (checks.COUNT_MAX, ""),
}


def _goal_tolerance(value, name, fail):
    """``"demonstrated"``, ``"free"`` or a tolerance >= 0 rad."""
    if isinstance(value, str):
        if value not in ("demonstrated", "free"):
            fail(f"{name} must be \"demonstrated\", \"free\" or a number of radians, got {value!r}")
        return value
    value = _number(value, name, fail, minimum=0.0)
    if value > 2 * math.pi:
        fail(f"{name} must be at most 2 pi rad, got {value!r}")
    return value


def goal_option(value):
    """A scene's ``goal_tolerance`` as :class:`~armadapt.SpatialDeformer` takes it."""
    return None if value == "free" else value


def _number(value, name, fail, minimum=None) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        fail(f"{name} must be a finite number, got {value!r}")
    if minimum is not None and value < minimum:
        fail(f"{name} must be >= {minimum}, got {value}")
    return float(value)


def _vector(value, name, fail) -> np.ndarray:
    """[x, y, z] in m, each within ``checks.DISTANCE_MAX`` of the origin."""
    if not isinstance(value, list) or len(value) != 3:
        fail(f"{name} must be [x, y, z] in metres, got {value!r}")
    out = np.array([_number(v, name, fail) for v in value])
    if np.any(np.abs(out) > checks.DISTANCE_MAX):
        fail(f"{name} must lie within {checks.DISTANCE_MAX:g} m of the origin, got {value!r}")
    return out
