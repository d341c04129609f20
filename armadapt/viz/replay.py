"""Replaying a run file: live in meshcat (``play``) or as one offline HTML file
(``write_html``), both drawn by :class:`~armadapt.viz.layers.SceneObjects`.

Per recorded step ``f`` at time ``t_f``: the joint poses of ``q_f``; the hand; its
trail at ``t_f - k * TRAIL_SPACING``; the halo of the body nearest the hand, coloured
by the run's recorded separation. Per replan ``i`` at ``t_i``: the recorded particles
and the plan ahead (the tool path of the planned weights from the phase at ``t_i`` to
the end of the motion), shown from ``t_i`` until the next replan (at most
:data:`REPLAN_HOLD` periods, so that a stale forecast does not linger while the robot
dwells). The taught mean path of the running motion is shown while it runs.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._io import write_text_atomic
from ..errors import ArmadaptError, RunFileError
from ..promp import ProMP
from ..robot import Robot
from ..sim.run import Run
from .layers import (
    N_BINS,
    NOMINAL_COLOR,
    PARTICLE_COLOR,
    PLAN_COLOR,
    TRAIL,
    TRAIL_SPACING,
    Look,
    SceneObjects,
    clearance_bin,
    limb_poses,
    line_object,
    points_object,
    set_camera,
)
from .recording import RecordingWindow
from .timeline import Timeline, quaternions_xyzw

REPLAN_HOLD = 2.5  # replan periods a forecast stays on screen without a newer one
PLAN_SAMPLES = 30  # points along a drawn plan
FORECAST_STEPS = 5  # forecast times drawn per replan in the HTML replay (all of them live)


def as_run(run) -> Run:
    return run if isinstance(run, Run) else Run.load(run)


def motion_files(run: Run) -> list[Path]:
    """The run's ProMP files; when the recorded paths are gone (a run copied from another
    machine), the same file names in the installed scene of that name."""
    files = [Path(p) for p in run.header.get("motion_files", [])]
    if all(p.is_file() for p in files):
        return files
    from ..scene import Scene

    try:
        shipped = {Path(p).name: Path(p) for p in Scene.load(run.header.get("scene_name", "")).motion_files.values()}
    except ArmadaptError:  # no such scene here: only the recorded paths count
        shipped = {}
    out = []
    for p in files:
        if p.is_file():
            out.append(p)
        elif p.name in shipped:
            out.append(shipped[p.name])
        else:
            raise RunFileError(f"motion file {p} of the run is missing (and scene "
                               f"{run.header.get('scene_name')!r} has no {p.name})")
    return out


@dataclass
class ReplayFrames:
    """Everything a replay draws, per recorded step and per replan (see module docstring)."""

    times: np.ndarray  # (F,) s from the first step
    q: np.ndarray  # (F, nq)
    hand: np.ndarray  # (F, 3), unseen steps filled with the last seen position
    hand_seen: np.ndarray  # (F,) bool
    trail: np.ndarray  # (F, TRAIL, 3)
    halo_body: np.ndarray  # (F,) nearest body, -1 if the hand is unseen
    halo_bin: np.ndarray  # (F,) colour step of the recorded separation
    motion: np.ndarray  # (F,) running motion
    running: np.ndarray  # (F,) bool: a motion is executing (not dwelling)
    replan_start: np.ndarray  # (R,) s
    replan_end: np.ndarray  # (R,) s
    particles: list  # R arrays (N, 3)
    plans: list  # R joint trajectories (K, nq) or None
    elbow: np.ndarray | None = None  # (F, 3) the person's elbow and shoulder (None: a hand alone)
    shoulder: np.ndarray | None = None

    @property
    def n_frames(self) -> int:
        return len(self.times)


def _filled(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward- then backward-filled copy of (F, 3) with NaN rows, and which were seen."""
    seen = np.all(np.isfinite(points), axis=1)
    if not np.any(seen):
        return np.zeros_like(points), seen
    idx = np.where(seen, np.arange(len(points)), -1)
    idx = np.maximum.accumulate(idx)
    idx[idx < 0] = np.flatnonzero(seen)[0]
    return points[idx], seen


def replay_frames(run: Run, objects: SceneObjects, motions, forecast_steps: int | None = FORECAST_STEPS,
                  stride: int = 1) -> ReplayFrames:
    """Derive :class:`ReplayFrames` from a run (every ``stride``-th recorded step)."""
    t_all = np.asarray(run["t"], dtype=float)
    if len(t_all) == 0:
        raise RunFileError("the run has no recorded steps")
    pick = np.arange(0, len(t_all), max(1, int(stride)))
    t0 = t_all[0]
    times = t_all[pick] - t0
    q = np.asarray(run["q"], dtype=float)[pick]
    hand_all, seen_all = _filled(np.asarray(run["hand"], dtype=float))
    hand, seen = hand_all[pick], seen_all[pick]
    lags = TRAIL_SPACING * np.arange(1, TRAIL + 1)
    lag_index = np.searchsorted(t_all, t_all[pick][:, None] - lags[None, :] - 1e-9)  # first step at or after
    trail = hand_all[np.clip(lag_index, 0, len(t_all) - 1)]
    body, _ = objects.nearest_body(q, np.where(seen[:, None], hand, np.nan))
    colour = clearance_bin(np.asarray(run["separation"], dtype=float)[pick], objects.margin)
    colour = np.where(body >= 0, np.minimum(colour, N_BINS - 1), -1)
    names = run.status_names()
    status = np.asarray(run["status"], dtype=int)[pick]
    dwell = np.isin(status, [names.index(n) for n in names if n.startswith("dwell")])
    starts, ends = _replan_windows(np.asarray(run["replan_t"], dtype=float), t_all[-1])
    particles = [_particles(p, forecast_steps) for p in run["prediction_points"]]
    plans = _plans(run, motions, t_all)
    elbow = shoulder = None
    if "elbow" in run.arrays and np.isfinite(np.asarray(run["elbow"], dtype=float)).any():
        elbow, _ = _filled(np.asarray(run["elbow"], dtype=float))
        shoulder, _ = _filled(np.asarray(run["shoulder"], dtype=float))
        elbow, shoulder = elbow[pick], shoulder[pick]
    return ReplayFrames(times, q, hand, seen, trail, body, colour, np.asarray(run["motion"], dtype=int)[pick],
                        ~dwell, starts - t0, ends - t0, particles, plans, elbow, shoulder)


def _replan_windows(replan_t: np.ndarray, t_end: float) -> tuple[np.ndarray, np.ndarray]:
    if len(replan_t) == 0:
        return replan_t, replan_t
    period = float(np.median(np.diff(replan_t))) if len(replan_t) > 1 else 0.05
    ends = np.minimum(np.append(replan_t[1:], np.inf), replan_t + REPLAN_HOLD * period)
    return replan_t, np.minimum(ends, t_end)


def forecast_steps_drawn(n_steps: int, forecast_steps: int | None) -> np.ndarray:
    """Indices of the ``forecast_steps`` recorded forecast steps (of ``n_steps``) that are
    drawn or exported, evenly spread from now to the horizon (all of them for None)."""
    if forecast_steps is None or n_steps <= forecast_steps:
        return np.arange(n_steps)
    return np.unique(np.rint(np.linspace(0, n_steps - 1, forecast_steps)).astype(int))


def plan_start(run: Run, t_all: np.ndarray, t_i: float, m: int) -> float:
    """The phase a plan of motion ``m`` taken over at ``t_i`` starts from: the run's phase
    at that step if motion ``m`` was running then, else 0 (the motion's start)."""
    f = min(int(np.searchsorted(t_all, t_i)), len(t_all) - 1)
    return float(run["phase"][f]) if int(run["motion"][f]) == m else 0.0


def _particles(points: np.ndarray, forecast_steps: int | None) -> np.ndarray:
    pts = np.asarray(points, dtype=float)
    if pts.ndim == 3:
        pts = pts[forecast_steps_drawn(len(pts), forecast_steps)]
    pts = pts.reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


def _plans(run: Run, motions, t_all: np.ndarray) -> list:
    out = []
    for t_i, w, m in zip(run["replan_t"], run["plan_weights"], run["plan_motion"], strict=True):
        z0 = plan_start(run, t_all, t_i, int(m))
        if z0 >= 0.995 or not 0 <= m < len(motions):
            out.append(None)
            continue
        out.append(motions[int(m)].trajectory(np.asarray(w, dtype=float), np.linspace(z0, 1.0, PLAN_SAMPLES)))
    return out


def check_shapes(run: Run, robot: Robot) -> None:
    """The run's arrays fit ``robot``: commands (steps, nq), hands (steps, 3), forecast
    points (replans, steps, points, 3)."""
    n = len(run["t"])
    expected = {"q": (n, robot.nq), "qd": (n, robot.nq), "hand": (n, 3), "hand_obs": (n, 3)}
    for key, shape in expected.items():
        if np.shape(run[key]) != shape:
            raise RunFileError(f"run {key} has shape {np.shape(run[key])}, robot {robot.name} needs {shape}")
    points = np.shape(run["prediction_points"])
    if len(run["replan_t"]) and (len(points) != 4 or points[-1] != 3):
        raise RunFileError(f"run prediction_points must be (replans, steps, particles, 3), got {points}")


def _setup(run: Run, collision: bool):
    robot = Robot.load(run.header.get("robot", "panda"))
    check_shapes(run, robot)
    look = Look(hand_radius=float(run.header.get("hand_radius", 0.06)))
    objects = SceneObjects(robot, collision=collision, margin=float(run.header.get("margin", 0.1)), look=look)
    motions = [ProMP.load(p) for p in motion_files(run)]
    return robot, objects, motions


def caption(run: Run) -> str:
    m = run.metrics
    head = f"{run.header.get('scene_name', '')}: mode {run.mode}, seed {run.header.get('seed', '')}"
    if m:
        head += (f"\nmin separation {m.get('min_separation', float('nan')):.3f} m, "
                 f"{m.get('time_in_margin', 0.0):.2f} s inside the {run.header.get('margin', 0.1):.2f} m margin, "
                 f"{m.get('contacts', 0)} contacts, {m.get('robot_motions', 0)} robot motions")
    return head + ("\ngreen: predicted particles of the hand (and arm), orange: plan ahead, grey: taught path, "
                   "gold: learned goals, tan: the person's hand and arm, halo: link nearest the hand "
                   "(green far, red near)")


# ---------------------------------------------------------------------- HTML
def build_recording(run, *, collision: bool = False, forecast_steps: int | None = FORECAST_STEPS,
                    stride: int = 1) -> tuple[RecordingWindow, Timeline]:
    """The replay as a recorded meshcat scene with its animation (see :func:`write_html`)."""
    import meshcat

    run = as_run(run)
    _, objects, motions = _setup(run, collision)
    frames = replay_frames(run, objects, motions, forecast_steps, stride)
    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    halos = {(int(b), int(k)) for b, k in zip(frames.halo_body, frames.halo_bin, strict=True) if b >= 0}
    objects.load(vis, goals=run["goals"], halos=halos)
    objects.draw_obstacles(vis, run.header.get("obstacles", []))
    set_camera(vis)
    timeline = Timeline(frames.times, root=vis.path.lower())
    _animate_robot(vis, timeline, objects, frames)
    _animate_hand(vis, timeline, frames)
    _animate_arm(vis, timeline, objects, frames, run)
    for body, k in sorted(halos):
        timeline.visible(objects.halo_path(body, k), (frames.halo_body == body) & (frames.halo_bin == k))
    _animate_replans(vis, timeline, objects, frames)
    _animate_nominal(vis, timeline, objects, motions, frames)
    window.send(timeline.lower())
    return window, timeline


def _animate_robot(vis, timeline: Timeline, objects: SceneObjects, frames: ReplayFrames) -> None:
    rots, origins = objects.joint_poses(frames.q)
    quats = quaternions_xyzw(rots)
    for i, j in enumerate(objects.joints):
        pose = np.eye(4)
        pose[:3, :3], pose[:3, 3] = rots[0, i], origins[0, i]
        vis[objects.joint_path(j)].set_transform(pose)
        timeline.transform(objects.joint_path(j), origins[:, i], quats[:, i])


def _animate_hand(vis, timeline: Timeline, frames: ReplayFrames) -> None:
    timeline.transform(SceneObjects.HAND, frames.hand)
    timeline.visible(SceneObjects.HAND, frames.hand_seen)
    for k in range(TRAIL):
        timeline.transform(SceneObjects.trail_path(k), frames.trail[:, k])
        timeline.visible(SceneObjects.trail_path(k), frames.hand_seen)


def _animate_arm(vis, timeline: Timeline, objects: SceneObjects, frames: ReplayFrames, run) -> None:
    """The person's forearm and upper arm, where the run recorded them."""
    if frames.elbow is None:
        return
    limbs = ((frames.hand, frames.elbow), (frames.elbow, frames.shoulder))
    lengths = [float(np.median(np.linalg.norm(b - a, axis=1))) for a, b in limbs]
    radii = (float(run.header.get("forearm_radius", 0.04)), float(run.header.get("upper_arm_radius", 0.055)))
    objects.draw_limbs(vis, lengths, radii)
    for name, (a, b) in zip(objects.LIMBS, limbs, strict=True):
        positions, rotations = limb_poses(a, b)
        timeline.transform(objects.limb_path(name), positions, quaternions_xyzw(rotations))
        timeline.visible(objects.limb_path(name), frames.hand_seen)


def _window_keys(start: float, end: float) -> tuple[list[float], list[bool]]:
    if start <= 0.0:
        return [0.0, end], [True, False]
    return [0.0, start, end], [False, True, False]


def _animate_replans(vis, timeline: Timeline, objects: SceneObjects, frames: ReplayFrames) -> None:
    look = objects.look
    for i, (start, end) in enumerate(zip(frames.replan_start, frames.replan_end, strict=True)):
        if end <= start:
            continue
        times, flags = _window_keys(float(start), float(end))
        if len(frames.particles[i]):
            path = objects.prediction_path(i)
            vis[path].set_object(points_object(frames.particles[i], PARTICLE_COLOR, look.particle_size, 0.8))
            timeline.visible(path, flags, times)
        if frames.plans[i] is not None:
            path = objects.plan_path(i)
            tool = objects.tool_path(frames.plans[i])
            vis[f"{path}/line"].set_object(line_object(tool, PLAN_COLOR))
            vis[f"{path}/dots"].set_object(points_object(tool, PLAN_COLOR, look.plan_dot_size))
            timeline.visible(path, flags, times)


def _animate_nominal(vis, timeline: Timeline, objects: SceneObjects, motions, frames: ReplayFrames) -> None:
    for m, motion in enumerate(motions):
        shown = (frames.motion == m) & frames.running
        if not np.any(shown):
            continue
        path = objects.nominal_path(m)
        vis[path].set_object(line_object(objects.tool_path(motion.mean(np.linspace(0, 1, 60))), NOMINAL_COLOR))
        timeline.visible(path, shown)


def write_html(run, out_html, *, collision: bool = False, forecast_steps: int | None = FORECAST_STEPS,
               stride: int = 1) -> Path:
    """Write the run as one self-contained HTML page with a meshcat animation (timeline
    controls under "Open Controls"); atomic."""
    run = as_run(run)
    window, _ = build_recording(run, collision=collision, forecast_steps=forecast_steps, stride=stride)
    title = f"armadapt replay: {run.header.get('scene_name', '')} {run.mode} seed {run.header.get('seed', '')}"
    return write_text_atomic(Path(out_html), window.html(title, caption(run)), "HTML replay")


# ---------------------------------------------------------------------- live
def play(run, *, speed: float = 1.0, collision: bool = False, open_browser: bool = False,
         wait_for_browser: bool = True, linger: bool = False, fps: float = 30.0, zmq_url: str | None = None,
         viewer=None, log=print) -> None:
    """Play the run in a live meshcat viewer at ``speed`` times real time, drawing at
    most ``fps`` frames per second; ``linger`` keeps the last frame served until Ctrl-C.
    A ``viewer`` passed in is used (and left open) instead of starting one."""
    from .viewer import Viewer

    if not speed > 0:
        raise RunFileError(f"speed must be > 0, got {speed}")
    run = as_run(run)
    robot, objects, motions = _setup(run, collision)
    frames = replay_frames(run, objects, motions, forecast_steps=None)
    own = viewer is None
    if own:
        viewer = Viewer(robot, collision=collision, goals=run["goals"], margin=objects.margin,
                        hand_radius=objects.look.hand_radius, zmq_url=zmq_url, open=open_browser)
    viewer.set_obstacles(run.header.get("obstacles", []))
    try:
        if wait_for_browser:
            log(f"waiting for a browser at {viewer.url} ...")
            viewer.wait()
        began = time.monotonic()
        _stream(viewer, frames, speed, fps)
        log(f"played {frames.times[-1]:.1f} s of {run.mode} at speed {speed:g} in {time.monotonic() - began:.1f} s")
        if linger:
            log("the viewer stays up; Ctrl-C to quit")
            _sleep_until_interrupted()
    finally:
        if own:
            viewer.close()


def _stream(viewer, frames: ReplayFrames, speed: float, fps: float) -> None:
    start = time.monotonic()
    while True:
        clock = (time.monotonic() - start) * speed
        f = min(int(np.searchsorted(frames.times, clock)), frames.n_frames - 1)
        r = int(np.searchsorted(frames.replan_start, frames.times[f], side="right")) - 1
        fresh = r >= 0 and frames.times[f] < frames.replan_end[r]
        replan = r if fresh else -1
        arm = None
        if frames.elbow is not None and frames.hand_seen[f]:
            arm = (frames.shoulder[f], frames.elbow[f], frames.hand[f])
        viewer.show(frames.q[f], hand=frames.hand[f] if frames.hand_seen[f] else None,
                    prediction=frames.particles[replan] if replan >= 0 else None,
                    plan=frames.plans[replan] if replan >= 0 else None, t=frames.times[f], arm=arm)
        if f == frames.n_frames - 1:
            return
        time.sleep(max(0.0, 1.0 / fps - (time.monotonic() - start - clock / speed)))


def _sleep_until_interrupted() -> None:
    try:
        while True:
            time.sleep(3600)
    except KeyboardInterrupt:
        pass
