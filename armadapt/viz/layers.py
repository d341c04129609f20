"""What a replay draws and where: the meshcat scene tree of a shared-workspace run.

Everything attached to the robot hangs under one node per joint,
``armadapt/robot/j<i>``, whose pose is the joint frame in the world; below it sit, at
fixed placements in that frame, the visual meshes (loaded by Pinocchio's
``MeshcatVisualizer``), or with ``collision=True`` the capsules armadapt computes
clearance with, and one translucent, inflated copy of each body's capsules per
clearance colour ("halos": the link nearest the hand is shown by making one of them
visible). So a frame of robot motion is one transform per joint, whatever the number
of meshes.

The rest: the hand (a sphere of the scene's hand radius) and its fading trail, the
learned goals (gold), the predicted particles (green, as the paper draws them), the
plan ahead of the tool (orange), the taught mean path (grey), and the table.

Colours of clearance ``d`` (m) against the margin ``m``: red at contact, yellow at
``d = m``, green from ``d = 2 m`` on, in :data:`N_BINS` steps.
"""

from __future__ import annotations

from dataclasses import dataclass

import meshcat.geometry as mg
import meshcat.transformations as mtf
import numpy as np
import pinocchio as pin
from pinocchio.visualize import MeshcatVisualizer

ROOT = "armadapt"
N_BINS = 6
TRAIL = 8  # spheres behind the hand
TRAIL_SPACING = 0.08  # s between them
HALO_INFLATION = 0.012  # m added to each capsule radius for its halo
PARTICLE_COLOR = 0x22BB33
PLAN_COLOR = 0xFF8C1A
NOMINAL_COLOR = 0x8A8A8A
GOAL_COLOR = 0xE8B923
HAND_COLOR = 0xE0A07A
OBSTACLE_COLOR = 0x8A9BA8
CAPSULE_COLOR = 0xB8C4D0


def clearance_rgb(distance, margin: float) -> np.ndarray:
    """RGB in [0, 1] (..., 3): red (d <= 0) -> yellow (d = margin) -> green (d >= 2 margin)."""
    s = np.clip(np.asarray(distance, dtype=float) / (2.0 * margin), 0.0, 1.0)
    red = np.clip(2.0 - 2.0 * s, 0.0, 1.0)
    green = np.clip(2.0 * s, 0.0, 1.0) * 0.85
    return np.stack([red, green, np.full_like(s, 0.1)], axis=-1)


def clearance_bin(distance, margin: float) -> np.ndarray:
    """Colour step 0 (contact) .. N_BINS - 1 (2 margins or more) of clearances (m)."""
    s = np.clip(np.nan_to_num(np.asarray(distance, dtype=float), nan=0.0) / (2.0 * margin), 0.0, 1.0)
    return np.rint(s * (N_BINS - 1)).astype(int)


def bin_color(k: int, margin: float) -> int:
    rgb = clearance_rgb(k / (N_BINS - 1) * 2.0 * margin, margin)
    return int(rgb[0] * 255) << 16 | int(rgb[1] * 255) << 8 | int(rgb[2] * 255)


def translation(p) -> np.ndarray:
    return mtf.translation_matrix(np.asarray(p, dtype=float))


CAMERA_TARGET = (0.6, 0.05, 0.25)  # m, world: between the robot base and the person
CAMERA_EYE = (0.25, -1.2, 0.95)


def set_camera(vis, eye=CAMERA_EYE, target=CAMERA_TARGET) -> None:
    """Point meshcat's orbiting camera from ``eye`` at ``target`` (world, m, z up).

    The orbit centre is the ``/Cameras/default`` node; the camera sits in its child
    ``rotated``, which turns three.js's y-up into z-up, so a world offset (x, y, z) is
    (x, z, -y) there.
    """
    offset = np.asarray(eye, dtype=float) - np.asarray(target, dtype=float)
    vis["/Cameras/default"].set_transform(translation(target))
    vis["/Cameras/default/rotated/<object>"].set_property("position", [offset[0], offset[2], -offset[1]])


class PointsMaterial(mg.Material):
    """Single-colour points (meshcat's own asks for per-vertex colours)."""

    def __init__(self, color: int, size: float, opacity: float = 1.0):
        super().__init__()
        self.color, self.size, self.opacity = color, size, opacity

    def lower(self, object_data):
        return {"uuid": self.uuid, "type": "PointsMaterial", "color": self.color, "size": self.size,
                "vertexColors": False, "transparent": self.opacity < 1.0, "opacity": self.opacity,
                "depthWrite": self.opacity >= 1.0}


def points_object(points, color: int, size: float, opacity: float = 1.0) -> mg.Points:
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return mg.Points(mg.PointsGeometry(pts.T), PointsMaterial(color, size, opacity))


def line_object(points, color: int) -> mg.Line:
    pts = np.asarray(points, dtype=np.float32).reshape(-1, 3)
    return mg.Line(mg.PointsGeometry(pts.T), mg.LineBasicMaterial(color=color))


def _material(color: int, opacity: float = 1.0) -> mg.MeshLambertMaterial:
    if opacity < 1.0:
        return mg.MeshLambertMaterial(color=color, transparent=True, opacity=opacity, depthWrite=False)
    return mg.MeshLambertMaterial(color=color)


def limb_poses(start, end) -> tuple[np.ndarray, np.ndarray]:
    """Frames (positions (F, 3), rotations (F, 3, 3)) at ``start`` (F, 3) whose y axis
    points to ``end``: where a limb drawn along y from the origin lies."""
    start, end = np.atleast_2d(start).astype(float), np.atleast_2d(end).astype(float)
    y = end - start
    y /= np.maximum(np.linalg.norm(y, axis=1, keepdims=True), 1e-12)
    helper = np.where(np.abs(y[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 0.0, 1.0]])
    x = np.cross(y, helper)
    x /= np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    return start, np.stack([x, y, np.cross(x, y)], axis=2)


def draw_capsule(node, a, b, radius: float, material) -> None:
    """A capsule from ``a`` to ``b`` (node frame, m) as a cylinder and two spheres."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    axis = b - a
    length = float(np.linalg.norm(axis))
    for name, centre in (("a", a), ("b", b)):
        node[name].set_object(mg.Sphere(radius), material)
        node[name].set_transform(translation(centre))
    if length < 1e-9:
        return
    y = axis / length  # three.js cylinders run along their y axis
    helper = np.array([1.0, 0.0, 0.0]) if abs(y[0]) < 0.9 else np.array([0.0, 0.0, 1.0])
    x = np.cross(y, helper)
    x /= np.linalg.norm(x)
    pose = np.eye(4)
    pose[:3, :3] = np.column_stack([x, y, np.cross(x, y)])
    pose[:3, 3] = 0.5 * (a + b)
    node["cylinder"].set_object(mg.Cylinder(length, radius), material)
    node["cylinder"].set_transform(pose)


@dataclass(frozen=True)
class Look:
    """Radii (m) of the drawn hand and goals."""

    hand_radius: float = 0.06
    goal_radius: float = 0.035
    particle_size: float = 0.012
    plan_dot_size: float = 0.012


class _VisualLoader(MeshcatVisualizer):
    """Pinocchio's mesh loading, with every mesh under its joint's node."""

    def getViewerNodeName(self, geometry_object, geometry_type):  # noqa: N802 - Pinocchio's name
        return f"{SceneObjects.joint_path(int(geometry_object.parentJoint))}/visual/{geometry_object.name}"


class SceneObjects:
    """Loads the static objects of a replay into a meshcat visualizer and names them."""

    def __init__(self, robot, *, collision: bool = False, margin: float = 0.1, look: Look = Look()):
        self.robot = robot
        self.collision = collision
        self.margin = float(margin)
        self.look = look
        cc = robot.capsule_clearance
        self.body_names = cc.body_names
        self.body_joint = cc.body_joint.copy()
        self.capsules = cc.capsules
        self.capsule_body = cc.primitive_body
        visual_joints = set() if collision else {int(g.parentJoint) for g in robot.visual_model().geometryObjects}
        # joints that carry something, in the chain's numbering (0 = universe)
        self.joints = sorted(visual_joints | {int(j) for j in self.body_joint})

    # ------------------------------------------------------------------ paths
    @staticmethod
    def joint_path(j: int) -> str:
        return f"{ROOT}/robot/j{j}"

    def halo_path(self, body: int, k: int) -> str:
        return f"{self.joint_path(int(self.body_joint[body]))}/halo/{self.body_names[body]}/{k}"

    HAND = f"{ROOT}/hand"
    GOALS = f"{ROOT}/goals"
    LIMBS = ("forearm", "upper_arm")  # the person's arm: wrist-elbow, elbow-shoulder

    @staticmethod
    def limb_path(name: str) -> str:
        return f"{ROOT}/person/{name}"

    def draw_limbs(self, vis, lengths, radii) -> None:
        """The person's forearm and upper arm as capsules of fixed ``lengths`` and
        ``radii`` (m), each in a frame whose origin is its start (wrist, elbow) and whose
        y axis runs along it (see :func:`limb_poses`)."""
        for name, length, radius in zip(self.LIMBS, lengths, radii, strict=True):
            draw_capsule(vis[self.limb_path(name)], np.zeros(3), [0.0, float(length), 0.0], float(radius),
                         _material(HAND_COLOR, 0.55))

    @staticmethod
    def trail_path(k: int) -> str:
        return f"{ROOT}/trail/{k}"

    @staticmethod
    def prediction_path(key) -> str:
        return f"{ROOT}/prediction/{key}"

    @staticmethod
    def plan_path(key) -> str:
        return f"{ROOT}/plan/{key}"

    @staticmethod
    def nominal_path(m: int) -> str:
        return f"{ROOT}/nominal/{m}"

    # ------------------------------------------------------------------ poses
    def joint_poses(self, q) -> tuple[np.ndarray, np.ndarray]:
        """World rotations (F, J, 3, 3) and origins (F, J, 3) of :attr:`joints` at (F, nq)."""
        rots, origins = self.robot.chain.forward(np.atleast_2d(q))
        idx = np.array(self.joints, dtype=int)
        return rots[:, idx], origins[:, idx]

    def nearest_body(self, q, hand) -> tuple[np.ndarray, np.ndarray]:
        """Index of the body nearest the hand sphere (F,) and its capsule clearance (F,) in m;
        -1 and NaN where the hand is unknown."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        hand = np.atleast_2d(np.asarray(hand, dtype=float))
        body = np.full(len(q), -1)
        dist = np.full(len(q), np.nan)
        ok = np.all(np.isfinite(hand), axis=1)
        if np.any(ok):
            d = self.robot.capsule_clearance.evaluate(q[ok], hand[ok][:, None, :], self.look.hand_radius).distance
            d = d[..., 0]
            body[ok] = np.argmin(d, axis=1)
            dist[ok] = d[np.arange(len(d)), body[ok]]
        return body, dist

    def tool_path(self, q_trajectory) -> np.ndarray:
        """Tool positions (K, 3) of a joint trajectory (K, nq)."""
        return self.robot.tool_position(np.atleast_2d(q_trajectory))

    # ------------------------------------------------------------------ loading
    def load(self, vis, *, goals=None, halos=None) -> None:
        """Draw the static scene into ``vis``; ``halos`` is a set of (body, colour step)
        to prepare (default: all of them)."""
        self._table(vis)
        for j in self.joints:
            vis[self.joint_path(j)].set_transform(np.eye(4))
        if self.collision:
            self._capsules(vis)
        else:
            self._visuals(vis)
        combos = halos if halos is not None else {(b, k) for b in range(len(self.body_names)) for k in range(N_BINS)}
        for body, k in sorted(combos):
            self._halo(vis, body, k)
            vis[self.halo_path(body, k)].set_property("visible", False)
        vis[self.HAND].set_object(mg.Sphere(self.look.hand_radius), _material(HAND_COLOR, 0.85))
        for k in range(TRAIL):
            fade = 1.0 - (k + 1) / (TRAIL + 1)
            sphere = mg.Sphere(self.look.hand_radius * (0.25 + 0.35 * fade))
            vis[self.trail_path(k)].set_object(sphere, _material(HAND_COLOR, 0.6 * fade))
        if goals is not None:
            self.draw_goals(vis, goals)

    OBSTACLES = f"{ROOT}/obstacles"

    def draw_obstacles(self, vis, obstacles) -> None:
        """The cell's static shapes and the person's seated body: ``obstacles`` are
        :class:`~armadapt.Obstacle` objects or their records (:meth:`Obstacle.record`);
        planes are left out (the table is drawn)."""
        vis[self.OBSTACLES].delete()
        for k, o in enumerate(obstacles):
            rec = o.record() if hasattr(o, "record") else o
            kind, size = rec["kind"], rec["size"]
            pose = np.eye(4)
            pose[:3, :3] = np.asarray(rec["rotation"], dtype=float)
            pose[:3, 3] = np.asarray(rec["position"], dtype=float)
            person = str(rec.get("name", "")).startswith("person")
            material = _material(HAND_COLOR if person else OBSTACLE_COLOR, 0.5 if person else 0.7)
            node = vis[f"{self.OBSTACLES}/{k}"]
            node.set_transform(pose)
            if kind == "box":
                node["shape"].set_object(mg.Box(size), material)
            elif kind == "sphere":
                node["shape"].set_object(mg.Sphere(size[0]), material)
            elif kind == "cylinder":  # three.js cylinders run along y, ours along z
                node["shape"].set_object(mg.Cylinder(size[1], size[0]), material)
                node["shape"].set_transform(mtf.rotation_matrix(np.pi / 2, [1.0, 0.0, 0.0]))
            elif kind == "capsule":
                draw_capsule(node["shape"], [0.0, 0.0, -0.5 * size[1]], [0.0, 0.0, 0.5 * size[1]], size[0], material)

    def draw_goals(self, vis, goals) -> None:
        vis[self.GOALS].delete()
        for k, g in enumerate(np.asarray(goals, dtype=float).reshape(-1, 3)):
            node = vis[f"{self.GOALS}/{k}"]
            node.set_object(mg.Sphere(self.look.goal_radius), _material(GOAL_COLOR, 0.55))
            node.set_transform(translation(g))

    def _table(self, vis) -> None:
        vis[f"{ROOT}/table"].set_object(mg.Box([1.9, 1.5, 0.02]), _material(0xC8B89A))
        vis[f"{ROOT}/table"].set_transform(translation([0.55, 0.0, -0.012]))

    def _visuals(self, vis) -> None:
        """The robot's visual meshes via Pinocchio's MeshcatVisualizer, re-parented."""
        visual = self.robot.visual_model()
        loader = _VisualLoader(self.robot.model, None, visual)
        loader.viewer = vis
        for geom in visual.geometryObjects:
            loader.loadViewerGeometryObject(geom, pin.GeometryType.VISUAL)
            placement = np.array(geom.placement.homogeneous)
            placement[:3, :3] = placement[:3, :3] @ np.diag(np.asarray(geom.meshScale, dtype=float))
            vis[loader.getViewerNodeName(geom, pin.GeometryType.VISUAL)].set_transform(placement)

    def _capsules(self, vis) -> None:
        material = _material(CAPSULE_COLOR)
        for i, cap in enumerate(self.capsules):
            node = vis[f"{self.joint_path(cap.joint)}/capsules/{i}"]
            draw_capsule(node, cap.a, cap.b, cap.radius, material)

    def _halo(self, vis, body: int, k: int) -> None:
        material = _material(bin_color(k, self.margin), 0.5)
        for i in np.flatnonzero(self.capsule_body == body):
            cap = self.capsules[i]
            draw_capsule(vis[f"{self.halo_path(body, k)}/{i}"], cap.a, cap.b, cap.radius + HALO_INFLATION, material)
