"""ROS 2 interchange: commands as ``sensor_msgs/msg/JointState``, runs as ROS 2 bags.

Messages are built and serialised (CDR) with ``rosbags``, so no ROS installation is
needed; the message definitions are ROS 2 Humble's, written into the bag, so Foxglove,
RViz (``ros2 bag play``) and ``rosbags`` itself read them.

An exported run (:func:`export_run`) has these topics, every message stamped (header
and bag time) with the run's own clock, ``t`` seconds from its start:

``/joint_states`` (sensor_msgs/msg/JointState)
    the commanded joint positions (rad) and velocities (rad/s) at every recorded step,
    under the robot's joint names (or the controller's, ``joint_names=``).
``/armadapt/plan`` (trajectory_msgs/msg/JointTrajectory)
    at each replan, the plan taken over: ``PLAN_POINTS`` points from the motion's phase
    at that moment to its end, positions ``q(z)`` and velocities ``dq/dz * r``, timed
    ``(z - z0) / r`` at the motion's nominal phase rate ``r``
    (:func:`armadapt.adapter.feasible_rate`; a slowed motion takes longer).
``/armadapt/hand`` (geometry_msgs/msg/PointStamped)
    the hand marker the adapter observed (m, world frame), where it saw one;
``/armadapt/hand_true`` (geometry_msgs/msg/PointStamped)
    the person's hand as simulated (a recorded run has only the observed one).
``/armadapt/forecast`` (visualization_msgs/msg/MarkerArray)
    at each replan, a DELETEALL then one SPHERE_LIST per sphere of the person (hand,
    forearm, ...): the particles' positions (m) at ``FORECAST_STEPS`` of the recorded
    forecast steps, with the sphere's diameter, green now fading to blue at the horizon;
    each lasts until the next replan.

Frames: positions are in ``frame_id`` (default ``"world"``, the scene's frame).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import shutil
import tempfile
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ._io import check_writable_target, remove_stale_temps
from .errors import InputError, RunFileError

log = logging.getLogger(__name__)

TOPIC_JOINT_STATES = "/joint_states"
TOPIC_PLAN = "/armadapt/plan"
TOPIC_HAND = "/armadapt/hand"
TOPIC_HAND_TRUE = "/armadapt/hand_true"
TOPIC_FORECAST = "/armadapt/forecast"
JOINT_STATE = "sensor_msgs/msg/JointState"
JOINT_TRAJECTORY = "trajectory_msgs/msg/JointTrajectory"
POINT_STAMPED = "geometry_msgs/msg/PointStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
PLAN_POINTS = 30  # points of a plan message
FORECAST_HOLD = 2.5  # replan periods a forecast lasts when no newer one follows
FORECAST_STEPS = 5  # forecast steps of a replan written (evenly spread from now to the horizon)


@functools.cache
def typestore():
    """The rosbags type store of the messages (ROS 2 Humble's definitions); one per process."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _ns(types, kind: str, seconds: float):
    """builtin_interfaces/``kind`` (Time or Duration) of ``seconds`` >= 0, to the nanosecond."""
    ns = int(round(float(seconds) * 1e9))
    return types[f"builtin_interfaces/msg/{kind}"](sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def _stamp(types, seconds: float):
    return _ns(types, "Time", seconds)


def _duration(types, seconds: float):
    return _ns(types, "Duration", seconds)


def _header(types, seconds: float, frame_id: str = ""):
    return types["std_msgs/msg/Header"](stamp=_stamp(types, seconds), frame_id=frame_id)


def _names(joint_names, n: int, where: str) -> list[str]:
    """Joint names from a sequence of strings, or anything with ``joint_names`` (a Robot,
    a ProMP); there must be ``n`` of them, all distinct."""
    names = getattr(joint_names, "joint_names", joint_names)
    if isinstance(names, str) or not isinstance(names, Sequence):
        raise InputError(f"{where}: joint names must be a sequence of strings or a Robot, got {joint_names!r}")
    names = list(names)
    if not all(isinstance(n_, str) and n_ for n_ in names):
        raise InputError(f"{where}: joint names must be non-empty strings, got {names!r}")
    if len(names) != n:
        raise InputError(f"{where}: {len(names)} joint names for {n} joints")
    if len(set(names)) != len(names):
        raise InputError(f"{where}: joint names repeat: {names!r}")
    return names


def _check_stamp(stamp, where: str) -> float:
    try:
        value = float(stamp)
    except (TypeError, ValueError):
        raise InputError(f"{where}: stamp must be a number of seconds, got {stamp!r}") from None
    if not np.isfinite(value) or value < 0:
        raise InputError(f"{where}: stamp must be a finite number of seconds >= 0, got {stamp!r}")
    return value


def joint_state(cmd, joint_names, stamp: float = 0.0, frame_id: str = "", types=None):
    """A ``sensor_msgs/msg/JointState`` (rosbags message) of a :class:`~armadapt.Command`:
    position ``cmd.q`` (rad), velocity ``cmd.qd`` (rad/s), no effort, stamped ``stamp``
    seconds. ``joint_names``: the robot (its joint names) or the controller's names in
    the robot's joint order. Its fields are those of ``rclpy``'s message of the same name.
    """
    q = np.asarray(cmd.q, dtype=np.float64)
    names = _names(joint_names, len(q), "joint_state")
    return _joint_state((types or typestore()).types, _check_stamp(stamp, "joint_state"), names, q, cmd.qd,
                        frame_id)


def _joint_state(types, stamp: float, names: list[str], q, qd, frame_id: str = ""):
    return types[JOINT_STATE](header=_header(types, stamp, frame_id), name=names,
                              position=np.array(q, dtype=np.float64), velocity=np.array(qd, dtype=np.float64),
                              effort=np.zeros(0))


# ---------------------------------------------------------------------- a run as a bag
def _color(types, r: float, g: float, b: float, a: float):
    return types["std_msgs/msg/ColorRGBA"](r=float(r), g=float(g), b=float(b), a=float(a))


def _point(types, xyz):
    return types["geometry_msgs/msg/Point"](x=float(xyz[0]), y=float(xyz[1]), z=float(xyz[2]))


def _marker(types, stamp: float, frame_id: str, ident: int, action: int, kind: int = 0, points=(), diameter=0.0,
            color=(0.0, 0.0, 0.0, 0.0), lifetime: float = 0.0, colors=()):
    g = types
    identity = g["geometry_msgs/msg/Pose"](position=_point(g, (0, 0, 0)),
                                           orientation=g["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0))
    return g["visualization_msgs/msg/Marker"](
             header=_header(g, stamp, frame_id), ns="forecast", id=ident, type=kind, action=action, pose=identity,
             scale=g["geometry_msgs/msg/Vector3"](x=float(diameter), y=float(diameter), z=float(diameter)),
             color=_color(g, *color), lifetime=_duration(g, lifetime), frame_locked=False,
             points=[_point(g, p) for p in points], colors=list(colors), texture_resource="",
             texture=g["sensor_msgs/msg/CompressedImage"](header=_header(g, 0.0), format="",
                                                          data=np.zeros(0, np.uint8)),
             uv_coordinates=[], text="", mesh_resource="",
             mesh_file=g["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
             mesh_use_embedded_materials=False)


def forecast_markers(types, stamp: float, points: np.ndarray, radii: Sequence[float], lifetime: float,
                     frame_id: str = "world"):
    """MarkerArray of one replan's forecast: ``points`` (steps, particles x spheres, 3)
    in particle-major order, ``radii`` (m) of a particle's spheres: a DELETEALL, then
    one SPHERE_LIST per sphere of the person with the sphere's diameter, its points
    coloured by forecast step (green now, blue at the horizon). Non-finite points (a
    sphere the person did not have) are left out."""
    marker = types["visualization_msgs/msg/Marker"]
    pts = np.asarray(points, dtype=float)
    steps, n_sph = len(pts), max(len(radii), 1)
    markers = [_marker(types, stamp, frame_id, 0, marker.DELETEALL)]
    fade = np.repeat(np.linspace(0.0, 1.0, steps) if steps > 1 else np.zeros(steps), pts.shape[1] // n_sph)
    for s in range(n_sph):
        xyz = pts[:, s::n_sph].reshape(-1, 3)
        keep = np.all(np.isfinite(xyz), axis=1)
        if not keep.any():
            continue
        colors = [_color(types, 0.1, 0.2 + 0.8 * (1 - f), 0.3 + 0.6 * f, 0.35) for f in fade[keep]]
        markers.append(_marker(types, stamp, frame_id, 1 + s, marker.ADD, marker.SPHERE_LIST, xyz[keep],
                               2.0 * float(radii[s] if len(radii) else 0.05), (0.1, 0.8, 0.3, 0.35), lifetime,
                               colors))
    return types[MARKER_ARRAY](markers=markers)


def _plan_message(types, stamp: float, promp, weights, z0: float, rate: float, names, frame_id: str = ""):
    z = np.linspace(z0, 1.0, PLAN_POINTS)
    q = promp.trajectory(weights, z)
    dq = promp.trajectory(weights, z, derivative=1) * rate
    points = [types["trajectory_msgs/msg/JointTrajectoryPoint"](
        positions=q[i].astype(np.float64), velocities=dq[i].astype(np.float64), accelerations=np.zeros(0),
        effort=np.zeros(0), time_from_start=_duration(types, (z[i] - z0) / rate)) for i in range(len(z))]
    return types[JOINT_TRAJECTORY](header=_header(types, stamp, frame_id), joint_names=list(names), points=points)


def _hand_message(types, stamp: float, xyz, frame_id: str):
    return types[POINT_STAMPED](header=_header(types, stamp, frame_id), point=_point(types, xyz))


def _messages(run, robot, motions, names, frame_id: str, forecast_steps: int | None):
    """(topic, seconds, message) of the whole run, in time order within each topic."""
    from .adapter import feasible_rate
    from .viz.replay import forecast_steps_drawn, plan_start

    ts = typestore().types
    t = np.asarray(run["t"], dtype=float)
    q, qd = np.asarray(run["q"], dtype=float), np.asarray(run["qd"], dtype=float)
    for i in range(len(t)):
        yield TOPIC_JOINT_STATES, t[i], _joint_state(ts, t[i], names, q[i], qd[i])
    for topic, key in ((TOPIC_HAND, "hand_obs"), (TOPIC_HAND_TRUE, "hand")):
        xyz = np.asarray(run[key], dtype=float)
        for k in np.flatnonzero(np.all(np.isfinite(xyz), axis=1)):
            yield topic, t[k], _hand_message(ts, t[k], xyz[k], frame_id)
    rates = [feasible_rate(robot, p) for p in motions]
    replan_t = np.asarray(run["replan_t"], dtype=float)
    for t_j, w, m in zip(replan_t, run["plan_weights"], run["plan_motion"], strict=True):
        z0 = plan_start(run, t, t_j, int(m))
        if 0 <= m < len(motions) and z0 < 1.0:
            yield TOPIC_PLAN, t_j, _plan_message(ts, t_j, motions[int(m)], np.asarray(w, dtype=float), z0,
                                                 rates[int(m)], names)
    period = float(np.median(np.diff(replan_t))) if len(replan_t) > 1 else 0.05
    radii = list(run.header.get("forecast_radii") or [run.header.get("forecast_radius", 0.05)])
    points = run["prediction_points"]
    if points.ndim == 4:
        points = points[:, forecast_steps_drawn(points.shape[1], forecast_steps)]
    for j, t_j in enumerate(replan_t):
        hold = min(float(replan_t[j + 1] - t_j) if j + 1 < len(replan_t) else np.inf, FORECAST_HOLD * period)
        yield TOPIC_FORECAST, t_j, forecast_markers(ts, t_j, points[j], radii, hold, frame_id)


TOPIC_TYPES = {TOPIC_JOINT_STATES: JOINT_STATE, TOPIC_PLAN: JOINT_TRAJECTORY, TOPIC_HAND: POINT_STAMPED,
               TOPIC_HAND_TRUE: POINT_STAMPED, TOPIC_FORECAST: MARKER_ARRAY}


def _check_run(run, robot) -> None:
    """The run fits the robot and its clocks can stamp messages (ROS time is >= 0)."""
    from .viz.replay import check_shapes

    check_shapes(run, robot)
    for key in ("t", "replan_t"):
        t = np.asarray(run[key], dtype=float)
        if len(t) and (not np.all(np.isfinite(t)) or t[0] < 0 or np.any(np.diff(t) < 0)):
            raise RunFileError(f"run {key} must be finite, >= 0 and non-decreasing to stamp messages with it")


def export_run(run, path, *, joint_names=None, frame_id: str = "world",
               forecast_steps: int | None = FORECAST_STEPS) -> Path:
    """Write ``run`` (a :class:`~armadapt.Run` or its file) as a ROS 2 bag (MCAP storage)
    with the topics in the module docstring. ``path`` ending in ``.mcap``: one MCAP file
    (Foxglove, ``ros2 bag play RUN.mcap``, rosbags); otherwise a rosbag2 folder (its
    ``metadata.yaml`` and one MCAP file), which must not exist yet. ``joint_names``: the
    controller's names in the robot's joint order (default: the robot's);
    ``forecast_steps``: forecast steps written per replan (None: all recorded). Written to a
    temporary place and moved into place at the end: a failure leaves nothing behind.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    from .promp import ProMP
    from .robot import Robot
    from .viz.replay import as_run, motion_files

    run = as_run(run)
    final = Path(path)
    as_file = final.suffix.lower() == ".mcap"
    if as_file:
        check_writable_target(final, "ROS 2 bag")
    elif final.exists():
        raise InputError(f"ROS 2 bag folder {final} exists already: choose a new name, or one ending in .mcap")
    else:
        check_writable_target(final, "ROS 2 bag folder")
    robot = Robot.load(run.header.get("robot", "panda"))
    _check_run(run, robot)
    names = _names(robot if joint_names is None else joint_names, robot.nq, "joint_names")
    motions = [ProMP.load(p) for p in motion_files(run)]
    log.info("exporting %d steps and %d replans of %s to %s", len(run["t"]), len(run["replan_t"]),
             run.header.get("scene_name", "the run"), final)
    remove_stale_temps(final)
    scratch = Path(tempfile.mkdtemp(prefix=f".{final.name}.", suffix=".tmp", dir=final.parent.resolve()))
    try:
        bag = scratch / final.stem
        store = typestore()
        with Writer(bag, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
            connections = {topic: writer.add_connection(topic, msgtype, typestore=store)
                           for topic, msgtype in TOPIC_TYPES.items()}
            for topic, seconds, msg in _messages(run, robot, motions, names, frame_id, forecast_steps):
                writer.write(connections[topic], int(round(seconds * 1e9)),
                             store.serialize_cdr(msg, TOPIC_TYPES[topic]))
        if as_file:
            (storage,) = bag.glob("*.mcap")
            storage.chmod(0o644)
            storage.replace(final)
        else:
            bag.replace(final)
    finally:
        with contextlib.suppress(OSError):
            shutil.rmtree(scratch)
    return final


def read_bag(path) -> dict[str, list[tuple[int, Any]]]:
    """Every message of a bag (MCAP file, rosbag2 folder or ROS 1 bag) by topic, as
    (bag time in ns, deserialised message); for tests and quick looks."""
    from rosbags.highlevel import AnyReader

    out: dict[str, list[tuple[int, Any]]] = {}
    with AnyReader([Path(path)], default_typestore=typestore()) as reader:
        for conn, stamp, raw in reader.messages():
            out.setdefault(conn.topic, []).append((stamp, reader.deserialize(raw, conn.msgtype)))
    return out
