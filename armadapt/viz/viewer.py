"""A live meshcat view of the robot, the hand and the forecast, for control scripts.

::

    viewer = Viewer(robot, goals=predictor.goals)      # starts meshcat's server
    print(viewer.url)                                   # open it in a browser
    ...
    viewer.show(cmd.q, hand=hand, prediction=adapter.last_prediction)   # ~30 Hz
    ...
    viewer.close()

``show`` draws exactly the state it is given and sends only what changed: one
transform per robot joint, the hand, its trail, the halo of the link nearest the
hand (coloured by its capsule clearance), and the particle cloud and plan when a new
one is passed (the same object again costs nothing; ``None`` hides it). Each message
is a round trip to the meshcat server (about 0.1 ms), so call it from a display loop
or every few control periods rather than at 1 kHz.
"""

from __future__ import annotations

import time
from collections import deque

import numpy as np
import zmq

from ..errors import ArmadaptError
from .layers import (
    N_BINS,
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
    translation,
)

LIMB_RADII = (0.045, 0.06)  # m, forearm and upper arm as drawn live

SERVER_TIMEOUT = 10.0  # s to wait for the meshcat server to answer


def _pose(rot, origin) -> np.ndarray:
    pose = np.eye(4)
    pose[:3, :3], pose[:3, 3] = rot, origin
    return pose


def prediction_points(prediction) -> np.ndarray:
    """Finite particle positions (N, 3) of a :class:`~armadapt.Prediction` or an array."""
    pts = getattr(prediction, "points", prediction)
    pts = np.asarray(pts, dtype=float)
    if pts.shape[-1:] != (3,):
        raise ArmadaptError(f"prediction points must end in 3 coordinates, got shape {pts.shape}")
    pts = pts.reshape(-1, 3)
    return pts[np.all(np.isfinite(pts), axis=1)]


class Viewer:
    """Live meshcat view of ``robot`` (see the module docstring).

    ``collision=True`` draws the capsule model instead of the visual meshes;
    ``zmq_url`` connects to a running ``meshcat-server`` instead of starting one;
    ``margin`` (m) scales the halo colours; ``hand_radius`` (m) the hand sphere.
    """

    def __init__(self, robot, *, collision: bool = False, goals=None, margin: float = 0.1,
                 hand_radius: float = 0.06, zmq_url: str | None = None, open: bool = False):
        import meshcat

        self.robot = robot
        self.objects = SceneObjects(robot, collision=collision, margin=margin, look=Look(hand_radius=hand_radius))
        try:
            self.vis = meshcat.Visualizer(zmq_url=zmq_url)
        except Exception as exc:  # meshcat raises bare RuntimeErrors / zmq errors
            raise ArmadaptError(f"could not start or reach the meshcat server: {exc}") from None
        self.vis.window.zmq_socket.setsockopt(zmq.RCVTIMEO, int(SERVER_TIMEOUT * 1000))
        self.vis.window.zmq_socket.setsockopt(zmq.LINGER, 0)
        self._closed = False
        self._visible: dict[str, bool] = {}
        self._halo: str | None = None
        self._trail: deque = deque()
        self._prediction = self._plan = self._q = None
        self._limb_lengths: tuple | None = None
        self._call(self.objects.load, self.vis, goals=goals)
        self._call(set_camera, self.vis)
        if open:
            self.vis.open()

    @property
    def url(self) -> str:
        """The viewer's web address (http://127.0.0.1:<port>/static/)."""
        return self.vis.url()

    @property
    def server_process(self):
        """The meshcat server subprocess this viewer started (None when it connected to one)."""
        return getattr(self.vis.window, "server_proc", None)

    def _call(self, fn, *args, **kwargs):
        if self._closed:
            raise ArmadaptError("the viewer is closed")
        try:
            return fn(*args, **kwargs)
        except zmq.Again:
            raise ArmadaptError(f"the meshcat server did not answer within {SERVER_TIMEOUT:.0f} s") from None

    def wait(self) -> None:
        """Block until a browser has the viewer open."""
        self.vis.window.zmq_socket.setsockopt(zmq.RCVTIMEO, -1)
        try:
            self._call(self.vis.wait)
        finally:
            self.vis.window.zmq_socket.setsockopt(zmq.RCVTIMEO, int(SERVER_TIMEOUT * 1000))

    def set_obstacles(self, obstacles) -> None:
        """Draw the cell's static shapes and the person's seated body
        (:class:`~armadapt.Obstacle` objects, e.g. ``scene.person_obstacles()``)."""
        self._call(self.objects.draw_obstacles, self.vis, obstacles)

    # ------------------------------------------------------------------ drawing
    def _set_visible(self, path: str, flag: bool) -> None:
        if self._visible.get(path) != flag:
            self.vis[path].set_property("visible", bool(flag))
            self._visible[path] = flag

    def show(self, q, hand=None, prediction=None, plan=None, t: float | None = None, arm=None) -> None:
        """Draw configuration ``q`` (nq,), the hand position (3,) in m (None: unseen),
        a prediction (a :class:`~armadapt.Prediction`, every sphere of the arm, or points
        (..., 3)), a plan (joint trajectory (K, nq) drawn as its tool path), the person's
        ``arm`` (shoulder, elbow, wrist (3,) each, e.g. ``predictor.arm_now()[:3]``) as
        forearm and upper-arm capsules; ``t`` (s) times the trail (default: the wall clock)."""
        q = self.robot.check_q(q, "q")
        self._call(self._show, q, hand, prediction, plan, time.monotonic() if t is None else float(t))
        self._call(self._show_arm, arm)

    def _show_arm(self, arm) -> None:
        points = None if arm is None else np.asarray(arm, dtype=float).reshape(3, 3)
        seen = points is not None and bool(np.all(np.isfinite(points)))
        for name in self.objects.LIMBS:
            self._set_visible(self.objects.limb_path(name), seen)
        if not seen:
            return
        shoulder, elbow, wrist = points
        limbs = ((wrist, elbow), (elbow, shoulder))
        lengths = tuple(round(float(np.linalg.norm(b - a)), 3) for a, b in limbs)
        if lengths != self._limb_lengths:  # capsules of these lengths (redrawn only when they change)
            self.objects.draw_limbs(self.vis, lengths, LIMB_RADII)
            self._limb_lengths = lengths
        for name, (a, b) in zip(self.objects.LIMBS, limbs, strict=True):
            position, rotation = limb_poses(a, b)
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = rotation[0], position[0]
            self.vis[self.objects.limb_path(name)].set_transform(pose)

    def _show(self, q, hand, prediction, plan, t) -> None:
        if self._q is None or not np.array_equal(q, self._q):
            rots, origins = self.objects.joint_poses(q)
            for i, j in enumerate(self.objects.joints):
                self.vis[self.objects.joint_path(j)].set_transform(_pose(rots[0, i], origins[0, i]))
            self._q = q.copy()
        hand = None if hand is None else np.asarray(hand, dtype=float).reshape(3)
        seen = hand is not None and bool(np.all(np.isfinite(hand)))
        self._set_visible(SceneObjects.HAND, seen)
        if seen:
            self.vis[SceneObjects.HAND].set_transform(translation(hand))
        self._show_trail(hand if seen else None, t)
        self._show_halo(q, hand if seen else None)
        if prediction is not self._prediction:
            self._prediction = prediction
            self._replace(SceneObjects.prediction_path("current"), None if prediction is None else
                          points_object(prediction_points(prediction), PARTICLE_COLOR, self.objects.look.particle_size,
                                        0.8))
        if plan is not self._plan:
            self._plan = plan
            path = SceneObjects.plan_path("current")
            if plan is None:
                self._set_visible(path, False)
            else:
                tool = self.objects.tool_path(self.robot.check_q(plan, "plan"))
                self.vis[f"{path}/line"].set_object(line_object(tool, PLAN_COLOR))
                self.vis[f"{path}/dots"].set_object(points_object(tool, PLAN_COLOR, self.objects.look.plan_dot_size))
                self._set_visible(path, True)

    def _replace(self, path: str, obj) -> None:
        if obj is None:
            self._set_visible(path, False)
            return
        self.vis[path].set_object(obj)
        self._set_visible(path, True)

    def _show_trail(self, hand, t: float) -> None:
        """The trail: hand positions sampled every TRAIL_SPACING s, newest first; only
        re-sent when a sample is added or expires."""
        before = len(self._trail), (self._trail[-1][0] if self._trail else None)
        if hand is not None and (not self._trail or t - self._trail[-1][0] >= TRAIL_SPACING):
            self._trail.append((t, hand.copy()))
        while len(self._trail) > TRAIL + 1 or (self._trail and t - self._trail[0][0] > (TRAIL + 1) * TRAIL_SPACING):
            self._trail.popleft()
        if (len(self._trail), (self._trail[-1][0] if self._trail else None)) == before:
            return
        behind = [p for s, p in list(self._trail)[:-1]][::-1]  # the newest sample is the hand itself
        for k in range(TRAIL):
            path = SceneObjects.trail_path(k)
            self._set_visible(path, k < len(behind))
            if k < len(behind):
                self.vis[path].set_transform(translation(behind[k]))

    def _show_halo(self, q, hand) -> None:
        path = None
        if hand is not None:
            body, dist = self.objects.nearest_body(q[None], hand[None])
            k = int(clearance_bin(dist, self.objects.margin)[0])
            path = self.objects.halo_path(int(body[0]), min(k, N_BINS - 1))
        if path != self._halo:
            if self._halo is not None:
                self._set_visible(self._halo, False)
            if path is not None:
                self._set_visible(path, True)
            self._halo = path

    # ------------------------------------------------------------------ lifetime
    def open(self) -> Viewer:
        """Open the viewer in the default web browser."""
        self.vis.open()
        return self

    def close(self) -> None:
        """Close the connection and stop the server this viewer started (idempotent)."""
        if self._closed:
            return
        self._closed = True
        self.vis.window.zmq_socket.close(linger=0)
        proc = self.server_process
        if proc is not None and proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout=5)
            except Exception:
                proc.kill()
                proc.wait()
        for stream in (getattr(proc, "stdout", None), getattr(proc, "stderr", None)):
            if stream is not None:
                stream.close()

    def __enter__(self) -> Viewer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - interpreter shutdown order varies
        try:
            self.close()
        except Exception:
            pass
