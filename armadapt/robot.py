"""Robot models: a Pinocchio model of the controlled joints with two collision models.

``Robot.load(name)`` reads ``robots/<name>.toml`` (shipped with armadapt);
``Robot.from_urdf(...)`` takes any arm. Joints that are not controlled (fingers, say)
are locked with ``pin.buildReducedModel`` at a given value or their neutral value.
URDF ``continuous`` joints become revolute joints with their URDF limits (else
+-2 pi), so that every controlled joint has one coordinate in radians.

Collision models (see :mod:`armadapt.capsules` and :mod:`armadapt.clearance`):

- ``"capsules"``: capsules from a primitives URDF where one is given (e.g.
  ``panda_collision.urdf``), else fitted around each link's collision mesh; either
  way checked to enclose every mesh vertex (radii are grown where they do not).
- ``"mesh"``: the URDF's collision geometry as it is, through Coal.
"""

from __future__ import annotations

import logging
import math
import os
import sys
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import coal
import numpy as np
import pinocchio as pin

from ._io import data_dir, did_you_mean, read_toml
from .capsules import build_capsule_model
from .clearance import CapsuleClearance, Clearance, MeshClearance, TrajectoryClearance
from .errors import RobotError
from .kinematics import JointChain

log = logging.getLogger(__name__)

COLLISION_MODELS = ("capsules", "mesh")
DEFAULT_ACCELERATION = 10.0  # rad/s^2 when neither URDF nor TOML says (URDF has no field)
HOME_INSET = 0.05  # of a joint's range: how far inside its limits a default home stays
HOME_SELF_CLEARANCE = 0.005  # m between the capsules of every self-collision pair at a default home
# rad/s^3 when neither says: the acceleration limit reached in 50 ms (URDF has no field;
# a conservative value: the Panda's datasheet allows 2 ms)
DEFAULT_JERK_RAMP = 0.05  # s


# ------------------------------------------------------------------ packages
def default_package_dirs() -> list[Path]:
    """Folders that hold ROS-style packages: env paths, then installed example-robot-data."""
    dirs: list[Path] = []
    for var in ("ARMADAPT_PACKAGE_PATH", "ROS_PACKAGE_PATH"):
        dirs += [Path(p) for p in os.environ.get(var, "").split(os.pathsep) if p]
    for entry in sys.path:
        share = Path(entry or ".") / "cmeel.prefix" / "share"
        if (share / "example-robot-data").is_dir():
            dirs.append(share)
    dirs.append(Path("/opt/openrobots/share"))
    unique = []
    for d in dirs:
        if d not in unique:
            unique.append(d)
    return unique


def resolve_path(ref: str, package_dirs: Sequence[Path], base: Path | None = None) -> Path:
    """A file path from ``package://pkg/rel``, an absolute path, or a path relative to ``base``."""
    if ref.startswith("package://"):
        rest = ref[len("package://"):]
        for folder in package_dirs:
            candidate = Path(folder) / rest
            if candidate.exists():
                return candidate
        searched = ", ".join(str(d) for d in package_dirs) or "nothing"
        raise RobotError(f"{ref}: not found in the package folders ({searched})")
    path = Path(ref)
    if not path.is_absolute() and base is not None:
        path = base / path
    return path


# ---------------------------------------------------------------------- URDF
def _is_xml(text) -> bool:
    """Whether ``text`` is URDF XML itself (a ROS ``robot_description``), not a path."""
    return isinstance(text, str) and text.lstrip().startswith("<")


def _read_urdf(path: Path, text: str | None = None) -> str:
    """URDF text (from ``path``, or ``text`` given) with ``continuous`` joints turned into
    revolute joints of +-2 pi (the URDF's own limits where it gives a range), so that
    every joint keeps one position coordinate."""
    try:
        root = ET.fromstring(text) if text is not None else ET.parse(path).getroot()
    except FileNotFoundError:
        raise RobotError(f"{path}: URDF file not found") from None
    except ET.ParseError as exc:
        raise RobotError(f"{path}: not valid XML ({exc})") from None
    except OSError as exc:
        raise RobotError(f"{path}: cannot read URDF ({exc.strerror or exc})") from None
    if root.tag != "robot":
        raise RobotError(f"{path}: the root element is <{root.tag}>, a URDF has <robot>")
    for joint in root.iter("joint"):
        if joint.get("type") == "continuous":
            joint.set("type", "revolute")
            limit = joint.find("limit")
            if limit is None:
                limit = ET.SubElement(joint, "limit", effort="0", velocity="3.14")
            lower, upper = _float_or(limit.get("lower"), 0.0), _float_or(limit.get("upper"), 0.0)
            if not lower < upper:  # none given, or the placeholder 0, 0
                limit.set("lower", str(-2 * math.pi))
                limit.set("upper", str(2 * math.pi))
    return ET.tostring(root, encoding="unicode")


def _float_or(text, default: float) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return default


def _last_chain_frame(model) -> str:
    """The default tool frame: the last frame carried by the last controlled joint (not
    the model's last frame, which may be a sensor on another branch)."""
    last = model.njoints - 1
    on_chain = [f.name for f in model.frames if f.parentJoint == last]
    return on_chain[-1] if on_chain else model.frames[model.nframes - 1].name


def _srdf_disabled_pairs(path: Path | None) -> set[frozenset[str]] | None:
    """Body pairs the SRDF disables; None without an SRDF."""
    if path is None:
        return None
    try:
        root = ET.parse(path).getroot()
    except FileNotFoundError:
        raise RobotError(f"{path}: SRDF file not found") from None
    except ET.ParseError as exc:
        raise RobotError(f"{path}: not valid XML ({exc})") from None
    return {frozenset((str(e.get("link1")), str(e.get("link2")))) for e in root.iter("disable_collisions")}


def _primitive_lists(model, geometry_model) -> dict[str, list]:
    """Per link: (kind, placement 4x4 in the joint frame, params, joint) of its primitives."""
    out: dict[str, list] = {}
    if geometry_model is None:
        return out
    for obj in geometry_model.geometryObjects:
        geom, pose = obj.geometry, obj.placement.homogeneous
        item: tuple[str, np.ndarray, tuple[float, ...]]
        if isinstance(geom, coal.Capsule):
            item = ("capsule", pose, (geom.radius, 2 * geom.halfLength))
        elif isinstance(geom, coal.Cylinder):
            item = ("cylinder", pose, (geom.radius, 2 * geom.halfLength))
        elif isinstance(geom, coal.Sphere):
            item = ("sphere", pose, (geom.radius,))
        elif isinstance(geom, coal.Box):
            item = ("box", pose, tuple(2 * np.asarray(geom.halfSide)))
        else:  # a mesh in the primitives file: the link's capsule is fitted instead
            continue
        out.setdefault(model.frames[obj.parentFrame].name, []).append((*item, int(obj.parentJoint)))
    return out


@dataclass(frozen=True)
class RobotSpec:
    """What a robot TOML says (paths resolved)."""

    name: str
    urdf: Path
    srdf: Path | None
    joints: tuple[str, ...] | None
    lock: dict
    tool_frame: str | None
    home: tuple[float, ...] | None
    limits: dict
    capsules: Path | None
    package_dirs: tuple[Path, ...]


def _finite_number(v) -> bool:
    return not isinstance(v, bool) and isinstance(v, int | float) and math.isfinite(v)


def read_spec(path: Path) -> RobotSpec:
    """Parse and check a robot TOML file."""
    doc = read_toml(path, RobotError, "robot")
    known = {"name", "description", "urdf", "srdf", "joints", "lock", "tool_frame", "home", "limits", "collision"}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise RobotError(f"{path}: unknown key {unknown[0]!r}{did_you_mean(unknown[0], known)} "
                         f"(known: {sorted(known)})")
    if "urdf" not in doc or not isinstance(doc["urdf"], str):
        raise RobotError(f"{path}: 'urdf' (a path or package:// URI) is required")
    dirs = tuple(default_package_dirs())
    base = path.parent
    urdf = resolve_path(doc["urdf"], dirs, base)
    if "srdf" in doc and not isinstance(doc["srdf"], str):
        raise RobotError(f"{path}: 'srdf' must be a path or package:// URI, got {doc['srdf']!r}")
    srdf = resolve_path(doc["srdf"], dirs, base) if doc.get("srdf") else None
    collision = doc.get("collision", {})
    if not isinstance(collision, dict):
        raise RobotError(f"{path}: [collision] must be a table")
    caps = collision.get("capsules", "fit")
    if not isinstance(caps, str):
        raise RobotError(f"{path}: collision.capsules must be \"fit\" or a URDF path, got {caps!r}")
    capsules = None if caps == "fit" else resolve_path(caps, dirs, base)
    joints = doc.get("joints")
    if joints is not None and (not isinstance(joints, list) or not all(isinstance(j, str) for j in joints)):
        raise RobotError(f"{path}: 'joints' must be a list of joint names")
    lock = doc.get("lock", {})
    if not isinstance(lock, dict) or not all(isinstance(v, int | float) for v in lock.values()):
        raise RobotError(f"{path}: [lock] must map joint names to numbers")
    if not all(_finite_number(v) for v in lock.values()):
        raise RobotError(f"{path}: [lock] values must be finite numbers")
    home = doc.get("home")
    if home is not None and (not isinstance(home, list) or not all(_finite_number(v) for v in home)):
        raise RobotError(f"{path}: 'home' must be a list of finite numbers")
    for key in ("name", "description", "tool_frame"):
        if key in doc and not isinstance(doc[key], str):
            raise RobotError(f"{path}: '{key}' must be a string, got {doc[key]!r}")
    limits = doc.get("limits", {})
    if not isinstance(limits, dict):
        raise RobotError(f"{path}: [limits] must be a table")
    return RobotSpec(
        str(doc.get("name", path.stem)), urdf, srdf, tuple(joints) if joints else None, dict(lock),
        doc.get("tool_frame"), tuple(float(v) for v in home) if home else None, dict(limits), capsules, dirs,
    )


# --------------------------------------------------------------------- Robot
class Robot:
    """An arm: Pinocchio model of the controlled joints, limits and collision bodies.

    Attributes: ``joint_names``, ``nq``, ``lower``/``upper`` (rad or m),
    ``velocity_limit`` (rad/s), ``acceleration_limit`` (rad/s^2), ``jerk_limit``
    (rad/s^3), ``home``,
    ``body_names`` (links with collision geometry), ``model`` (reduced Pinocchio
    model), ``collision`` ("capsules" or "mesh").
    """

    def __init__(self, *, name, model, full_model, locked, q_reference, mesh_geometry, capsules, body_names,
                 mesh_bodies, limits, home, tool_frame, disabled_pairs, collision, urdf_xml, package_dirs,
                 enclosure, home_given: bool = True):
        if collision not in COLLISION_MODELS:
            raise RobotError(f"collision must be one of {COLLISION_MODELS}, got {collision!r}")
        self.name = name
        self.model = model
        self.data = model.createData()
        self._recipe: dict | None = None  # how from_urdf built it (see __reduce__)
        self._full_model, self._locked, self._q_reference = full_model, locked, q_reference
        self._urdf_xml, self._package_dirs = urdf_xml, tuple(str(d) for d in package_dirs)
        self.mesh_geometry = mesh_geometry
        self.chain = JointChain.from_model(model)
        self.joint_names = tuple(model.names[i] for i in range(1, model.njoints))
        self.nq = model.nq
        self.lower = np.array(limits["lower"], dtype=float)
        self.upper = np.array(limits["upper"], dtype=float)
        self.velocity_limit = np.array(limits["velocity"], dtype=float)
        self.acceleration_limit = np.array(limits["acceleration"], dtype=float)
        self.jerk_limit = np.array(limits["jerk"], dtype=float)
        for arr in (self.lower, self.upper, self.velocity_limit, self.acceleration_limit, self.jerk_limit):
            arr.setflags(write=False)
        self.home = np.array(home, dtype=float)
        self.tool_frame = tool_frame
        self.capsules = tuple(capsules)
        self.capsule_clearance = CapsuleClearance(self.chain, self.capsules, body_names)
        self.mesh_clearance = MeshClearance(model, mesh_geometry, [b for b, _ in mesh_bodies],
                                            [ids for _, ids in mesh_bodies])
        self.collision = collision
        self._engine = self.capsule_clearance if collision == "capsules" else self.mesh_clearance
        self.body_names = self._engine.body_names
        self.enclosure = tuple(enclosure)
        self.self_pairs = self._self_pairs(disabled_pairs or set())
        if disabled_pairs is None:  # no SRDF: leave out the pairs that touch by construction
            self.self_pairs = self._without_structural_contacts(self.self_pairs, home_given)
        if not home_given:
            self.home = self._free_home(self.home)
        self.displacement_bound = self._displacement_bound()

    # ------------------------------------------------------------ construction
    @classmethod
    def load(cls, name: str, collision: str = "capsules") -> Robot:
        """Load a shipped robot (``robots/<name>.toml``), a robot TOML file path, or a URDF
        (a path or ``package://`` URI ending in ``.urdf``: :meth:`from_urdf` with its
        defaults, every movable joint controlled)."""
        if str(name).endswith(".urdf"):
            return cls.from_urdf(str(name), collision=collision)
        path = Path(name)
        if path.suffix != ".toml":
            path = data_dir("robots") / f"{name}.toml"
            if not path.exists():
                shipped = sorted(p.stem for p in data_dir("robots").glob("*.toml"))
                raise RobotError(f"unknown robot {name!r} (shipped robots: {', '.join(shipped)}; "
                                 "or a robot TOML file, or a URDF)")
        spec = read_spec(path)
        try:
            return cls.from_urdf(
                spec.urdf, spec.srdf, spec.package_dirs, joints=spec.joints, lock=spec.lock, collision=collision,
                capsules=spec.capsules, tool_frame=spec.tool_frame, home=spec.home, limits=spec.limits,
                name=spec.name,
            )
        except RobotError as exc:  # the values came from the robot file: name it too
            raise RobotError(f"{path}: {exc}") from None

    @classmethod
    def from_urdf(
        cls,
        urdf,
        srdf=None,
        package_dirs=(),
        joints: Sequence[str] | None = None,
        lock: Mapping[str, float] | None = None,
        collision: str = "capsules",
        *,
        capsules=None,
        tool_frame: str | None = None,
        home: Sequence[float] | None = None,
        limits: Mapping | None = None,
        name: str | None = None,
    ) -> Robot:
        """Any arm from its URDF; see the module docstring for what each option does.

        ``capsules``: a URDF with primitive collision shapes to take capsules from
        (default: fit capsules around the collision meshes). ``limits``: overrides,
        each a list in joint order or a {joint: value} table, keys ``lower``,
        ``upper``, ``velocity``, ``acceleration``, ``jerk``.
        """
        if collision not in COLLISION_MODELS:
            raise RobotError(f"collision must be one of {COLLISION_MODELS}, got {collision!r}")
        dirs = [Path(d) for d in package_dirs] + default_package_dirs()
        if _is_xml(urdf):
            urdf_path = Path("<robot_description>")
            xml = _read_urdf(urdf_path, urdf)
            name = name or ET.fromstring(xml).get("name") or "robot"
        else:
            urdf_path = resolve_path(str(urdf), dirs)
            xml = _read_urdf(urdf_path)
        try:
            full = pin.buildModelFromXML(xml)
        except Exception as exc:  # pinocchio raises ValueError/RuntimeError for broken URDFs
            raise RobotError(f"{urdf_path}: Pinocchio cannot build a model ({exc})") from None
        _, locked_ids, q_ref = _choose_joints(full, joints, lock or {}, urdf_path)
        str_dirs = [str(d) for d in dirs]
        try:
            mesh_full = pin.buildGeomFromUrdfString(full, xml, pin.GeometryType.COLLISION, package_dirs=str_dirs)
            prim_full = None
            if capsules is not None:
                cap_path = resolve_path(str(capsules), dirs)
                cap_xml = _read_urdf(cap_path)
                prim_full = pin.buildGeomFromUrdfString(full, cap_xml, pin.GeometryType.COLLISION,
                                                        package_dirs=str_dirs)
        except RobotError:
            raise
        except Exception as exc:
            raise RobotError(f"{urdf_path}: cannot load collision geometry ({exc})") from None
        geoms = [mesh_full] + ([prim_full] if prim_full is not None else [])
        if locked_ids:
            try:
                model, reduced = pin.buildReducedModel(full, geoms, locked_ids, q_ref)
            except ValueError as exc:  # e.g. a joint and a link of the same name (Unitree's Z1)
                raise RobotError(f"{urdf_path}: Pinocchio cannot lock joints {[full.names[i] for i in locked_ids]} "
                                 f"({exc}); control them too (joints=...) or rename the duplicate frame") from None
        else:  # nothing to lock: the model as it is
            model, reduced = full, geoms
        mesh_geom = reduced[0]
        prim_geom = reduced[1] if prim_full is not None else None
        mesh_bodies = _bodies(model, mesh_geom)
        if not mesh_bodies:
            raise RobotError(f"{urdf_path}: no link has collision geometry")
        chain = JointChain.from_model(model)
        prim_bodies = _bodies(model, prim_geom) if prim_geom is not None else []
        caps, body_names, enclosure = build_capsule_model(model, chain, mesh_geom, mesh_bodies, prim_bodies,
                                                          _primitive_lists(model, prim_geom))
        disabled = _srdf_disabled_pairs(resolve_path(str(srdf), dirs) if srdf is not None else None)
        lim = _limits(model, limits or {}, urdf_path)
        home_q = _home(model, home, lim, urdf_path)
        frame = tool_frame if tool_frame is not None else _last_chain_frame(model)
        if not model.existFrame(frame):
            raise RobotError(f"{urdf_path}: tool frame {frame!r} is not a frame of the model")
        robot = cls(
            name=name or urdf_path.stem, model=model, full_model=full, locked=locked_ids, q_reference=q_ref,
            mesh_geometry=mesh_geom, capsules=caps, body_names=body_names, mesh_bodies=mesh_bodies, limits=lim,
            home=home_q, tool_frame=frame, disabled_pairs=disabled, collision=collision, urdf_xml=xml,
            package_dirs=dirs, enclosure=enclosure, home_given=home is not None,
        )
        log.info("%s: %d joints, %d bodies, %d self-collision pairs, tool frame %s", robot.name, robot.nq,
                 len(body_names), len(robot.self_pairs), frame)
        robot._recipe = dict(urdf=urdf if _is_xml(urdf) else str(urdf_path), srdf=None if srdf is None else str(srdf),
                             package_dirs=tuple(str(d) for d in package_dirs), joints=joints,
                             lock=dict(lock or {}), capsules=None if capsules is None else str(capsules),
                             tool_frame=tool_frame, home=None if home is None else tuple(home),
                             limits={k: (dict(v) if isinstance(v, Mapping) else np.asarray(v).tolist())
                                     for k, v in (limits or {}).items()}, name=name)
        return robot

    def __reduce__(self):
        """Pickled as the recipe it was built from (a worker process rebuilds it)."""
        return _rebuild, (self._recipe, self.collision)

    def with_collision(self, collision: str) -> Robot:
        """The same robot with the other collision model selected (shares the models)."""
        clone = object.__new__(Robot)
        clone.__dict__.update(self.__dict__)
        if collision not in COLLISION_MODELS:
            raise RobotError(f"collision must be one of {COLLISION_MODELS}, got {collision!r}")
        clone.collision = collision
        clone._engine = self.capsule_clearance if collision == "capsules" else self.mesh_clearance
        clone.body_names = clone._engine.body_names
        clone.data = self.model.createData()
        return clone

    def visual_model(self):
        """The reduced visual GeometryModel (loaded on first use: meshes are slow)."""
        if getattr(self, "_visual", None) is None:
            vis = pin.buildGeomFromUrdfString(self._full_model, self._urdf_xml, pin.GeometryType.VISUAL,
                                              package_dirs=list(self._package_dirs))
            _, reduced = pin.buildReducedModel(self._full_model, [vis], self._locked, self._q_reference)
            self._visual = reduced[0]
        return self._visual

    # -------------------------------------------------------------- kinematics
    def check_q(self, q, where: str = "q") -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape[-1:] != (self.nq,):
            raise RobotError(f"{where} must have {self.nq} entries ({', '.join(self.joint_names)}), got {q.shape}")
        if not np.all(np.isfinite(q)):
            raise RobotError(f"{where} contains NaN or inf")
        return q

    def frame_placement(self, q, frame: str | None = None) -> np.ndarray:
        """4x4 world placement of ``frame`` (default: the tool frame) at ``q``."""
        q = self.check_q(q)
        name = frame or self.tool_frame
        if not self.model.existFrame(name):
            raise RobotError(f"{name!r} is not a frame of robot {self.name}")
        fid = self.model.getFrameId(name)
        pin.framesForwardKinematics(self.model, self.data, q)
        return self.data.oMf[fid].homogeneous.copy()

    def tool_position(self, q) -> np.ndarray:
        """World position (m) of the tool frame at ``q``; ``q`` (nq,) or (K, nq)."""
        q = self.check_q(q)
        if q.ndim == 1:
            return self.frame_placement(q)[:3, 3]
        return np.array([self.frame_placement(qk)[:3, 3] for qk in q])

    def within_limits(self, q, tol: float = 1e-9) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower - tol) and np.all(q <= self.upper + tol))

    # --------------------------------------------------------------- clearance
    def clearance(self, q, centers, radii, jacobian: bool = False) -> Clearance:
        """Signed distances of every body to every sphere at ``q`` (see docs/architecture.md)."""
        q = self.check_q(q)
        if q.ndim != 1:
            raise RobotError(f"clearance takes one configuration of shape ({self.nq},); use clearance_batch")
        return self._engine.evaluate(q[None, :], centers, radii, jacobian)[0]

    def capsule_distance(self, q, a, b, radius: float, activation: float = np.inf) -> float:
        """Smallest signed distance (m) from the robot at ``q`` to a capsule (axis ``a``-``b``,
        ``radius``), e.g. a person's forearm: exact on the mesh model (Coal), else the
        same through dense spheres of the capsule's radius (error below 0.1 mm)."""
        q = self.check_q(q)
        if hasattr(self._engine, "capsule_distance"):
            return self._engine.capsule_distance(q, a, b, radius, activation)
        a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
        n = max(int(np.ceil(np.linalg.norm(b - a) / 0.005)), 1) + 1
        centres = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        return float(self.capsule_clearance.nearest(q[None], centres, float(radius), 1, False).min)

    def clearance_batch(self, q, centers, radii, jacobian: bool = False, activation: float = np.inf,
                        ) -> TrajectoryClearance:
        """Distances along a trajectory ``q`` (K, nq); spheres (S, 3) or (K, S, 3).

        Pairs whose bounding spheres are farther than ``activation`` are skipped
        cheaply (a lower bound >= activation is reported, ``active`` False).
        """
        q = np.atleast_2d(self.check_q(q))
        return self._engine.evaluate(q, centers, radii, jacobian, activation)

    def _self_pairs(self, disabled) -> tuple[tuple[int, int], ...]:
        names = self.capsule_clearance.body_names
        joints = self.capsule_clearance.body_joint
        parents = self.chain.parent
        pairs = []
        for i in range(len(names)):
            for j in range(i + 1, len(names)):
                ji, jj = joints[i], joints[j]
                adjacent = ji == jj or parents[ji] == jj or parents[jj] == ji
                if adjacent or frozenset((names[i], names[j])) in disabled:
                    continue
                pairs.append((i, j))
        return tuple(pairs)

    def self_clearance(self, q) -> tuple[float, tuple[str, str] | None]:
        """Smallest capsule distance between body pairs the SRDF does not disable.

        Returns (distance in m, (body, body)); (inf, None) without pairs.
        """
        q = self.check_q(q)
        dist = self._pair_distances(q, self.self_pairs)
        if not len(dist):
            return float("inf"), None
        k = int(np.argmin(dist))
        names = self.capsule_clearance.body_names
        i, j = self.self_pairs[k]
        return float(dist[k]), (names[i], names[j])

    def _pair_distances(self, q, pairs) -> np.ndarray:
        """Capsule distance (Coal, signed) of each body pair at ``q``, (len(pairs),)."""
        a, b = self.capsule_clearance.world_segments(q)
        start = self.capsule_clearance.body_start
        req, res = coal.DistanceRequest(), coal.DistanceResult()
        req.enable_signed_distance = True
        shapes = [capsule_shape(a[p], b[p], cap.radius) for p, cap in enumerate(self.capsule_clearance.capsules)]
        out = np.full(len(pairs), np.inf)
        for k, (i, j) in enumerate(pairs):
            for p in range(start[i], start[i + 1]):
                for r in range(start[j], start[j + 1]):
                    res.clear()
                    out[k] = min(out[k], coal.distance(shapes[p][0], shapes[p][1], shapes[r][0], shapes[r][1],
                                                       req, res))
        return out

    def _without_structural_contacts(self, pairs, home_given: bool = True,
                                     samples: int = 60) -> tuple[tuple[int, int], ...]:
        """``pairs`` without those whose capsules touch at the home pose (when the robot's
        description gives one) or in most of ``samples`` random poses (seeded): without an
        SRDF, these are pairs that overlap by construction (a link's capsule reaching into
        its neighbour's), as MoveIt's setup assistant disables "default" and "always"
        colliding pairs."""
        if not pairs:
            return pairs
        rng = np.random.default_rng(0)
        lo, hi = np.maximum(self.lower, -np.pi), np.minimum(self.upper, np.pi)
        touching = self._pair_distances(self.home, pairs) < 0.0 if home_given else np.zeros(len(pairs), bool)
        hits = np.zeros(len(pairs))
        for _ in range(samples):
            hits += self._pair_distances(rng.uniform(lo, hi), pairs) < 0.0
        keep = ~touching & (hits < 0.5 * samples)
        return tuple(p for p, k in zip(pairs, keep, strict=True) if k)

    def _free_home(self, start: np.ndarray, iterations: int = 60) -> np.ndarray:
        """The default home: ``start`` (the model's neutral pose moved inside the limits)
        if every self-collision pair keeps ``HOME_SELF_CLEARANCE`` there; else the pose
        a coordinate search reaches from it (each step moves the one joint, by 0.2 rad
        halving to 3 mrad, that most raises the smallest pair distance). Where none is
        found the neutral pose stays and a warning says which pair collides (give
        ``home``)."""
        pairs = self.self_pairs
        if not pairs:
            return start
        def worst(q):
            dist = self._pair_distances(q, pairs)
            k = int(np.argmin(dist))
            return float(dist[k]), pairs[k]
        q, (d, pair) = start.copy(), worst(start)
        lo, hi = _inner_limits(self.lower, self.upper)
        step = 0.2
        for _ in range(iterations):
            if d >= HOME_SELF_CLEARANCE:
                if not np.array_equal(q, start):
                    log.info("%s: the neutral pose collides with itself; default home %s", self.name,
                             np.round(q, 3).tolist())
                return q
            moving = self._joints_between(*pair)  # the joints that move the closest pair apart
            trials = [np.clip(q + sign * step * np.eye(self.nq)[i], lo, hi) for i in moving for sign in (1, -1)]
            if not trials:
                break
            results = [worst(c) for c in trials]
            k = int(np.argmax([r[0] for r in results]))
            if results[k][0] <= d + 1e-6:
                step *= 0.5
                if step < 3e-3:
                    break
                continue
            q, (d, pair) = trials[k], results[k]
        distance, pair = self.self_clearance(start)
        log.warning("%s: no self-collision-free default home found near the neutral pose (%s %.1f cm into each "
                    "other there); give home=... (or 'home' in the robot file)", self.name, pair, -distance * 100)
        return start

    def _joints_between(self, body_a: int, body_b: int) -> list[int]:
        """Columns of the joints that move body ``a`` relative to body ``b`` (those above
        either body but not above both)."""
        def above(body):
            out, j = set(), int(self.capsule_clearance.body_joint[body])
            while j > 0:
                out.add(j)
                j = int(self.chain.parent[j])
            return out
        a, b = above(body_a), above(body_b)
        return sorted(int(self.chain.q_index[j]) for j in a ^ b if self.chain.q_index[j] >= 0)

    def _displacement_bound(self) -> np.ndarray:
        """(n_bodies, nq) lever arms ``rho``: any point of body b moves at most
        ``sum_i rho[b, i] |dq_i|`` when the joints move by ``dq`` (m per rad or m/m).

        For a revolute joint i supporting b, ``rho`` bounds the distance from joint i's
        origin to any point of the body (sum of the fixed offsets along the chain plus
        the body's extent); for prismatic joints it is 1.
        """
        engine = self._engine
        ch = self.chain
        caps = self.capsule_clearance
        bound = np.zeros((engine.n_bodies, self.nq))
        for b in range(len(engine.body_names)):
            if engine is caps:
                mine = caps.capsules[caps.body_start[b]:caps.body_start[b + 1]]
                extent = max(max(np.linalg.norm(c.a), np.linalg.norm(c.b)) + c.radius for c in mine)
            else:
                extent = float(np.linalg.norm(engine.body_centre[b])) + engine.body_radius[b]
            joint = int(engine.body_joint[b])
            reach, i = extent, joint
            while i > 0:
                col = ch.q_index[i]
                bound[b, col] = 1.0 if ch.kind[i] == 1 else reach
                reach += float(np.linalg.norm(ch.trans[i]))
                if ch.kind[i] == 1:
                    reach += float(max(abs(self.lower[col]), abs(self.upper[col])))
                i = ch.parent[i]
        return bound

    def __repr__(self) -> str:
        return f"Robot({self.name!r}, nq={self.nq}, bodies={len(self.body_names)}, collision={self.collision!r})"


def _rebuild(recipe: dict, collision: str) -> Robot:
    """A robot from :attr:`Robot._recipe` (see :meth:`Robot.__reduce__`)."""
    recipe = dict(recipe)
    return Robot.from_urdf(recipe.pop("urdf"), recipe.pop("srdf"), recipe.pop("package_dirs"),
                           recipe.pop("joints"), recipe.pop("lock"), collision, **recipe)


def capsule_shape(a, b, radius):
    """A coal.Capsule and its world transform for the segment [a, b]."""
    axis = b - a
    length = float(np.linalg.norm(axis))
    rot = np.eye(3)
    if length > 1e-12:
        z = axis / length
        x = np.cross(z, [1.0, 0.0, 0.0] if abs(z[0]) < 0.9 else [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        rot = np.column_stack([x, np.cross(z, x), z])
    return coal.Capsule(radius, length), coal.Transform3s(rot, 0.5 * (a + b))


def _choose_joints(full, joints, lock, where):
    movable = [full.names[i] for i in range(1, full.njoints) if full.joints[i].nq > 0]
    if joints is None:
        joints = [n for n in movable if n not in lock]
    for name in list(joints) + list(lock):
        if name not in movable:
            raise RobotError(f"{where}: unknown joint {name!r} (movable joints: {', '.join(movable)})")
    both = set(joints) & set(lock)
    if both:
        raise RobotError(f"{where}: joint {sorted(both)[0]!r} is both controlled and locked")
    if not joints:
        raise RobotError(f"{where}: no joint left to control")
    q_ref = pin.neutral(full)
    locked_ids = []
    for name in movable:
        if name in joints:
            continue
        jid = full.getJointId(name)
        if name in lock:
            q_ref[full.joints[jid].idx_q] = float(lock[name])
        locked_ids.append(jid)
    return tuple(joints), locked_ids, q_ref


def _bodies(model, geometry_model) -> list[tuple[str, list[int]]]:
    """Links with collision geometry, in kinematic order: (link name, geometry ids)."""
    groups: dict[str, list[int]] = {}
    order: dict[str, tuple[int, int]] = {}
    for gid, obj in enumerate(geometry_model.geometryObjects):
        link = model.frames[obj.parentFrame].name
        groups.setdefault(link, []).append(gid)
        order.setdefault(link, (obj.parentJoint, gid))
    return [(link, groups[link]) for link in sorted(groups, key=lambda n: order[n])]


def _per_joint(value, names, key, where) -> Mapping:
    if isinstance(value, Mapping):
        unknown = [k for k in value if k not in names]
        if unknown:
            raise RobotError(f"{where}: limits.{key}: unknown joint {unknown[0]!r}")
        return value
    items = value if isinstance(value, list | tuple) else [value]
    if not all(not isinstance(v, bool) and isinstance(v, int | float | np.floating | np.integer) for v in items):
        raise RobotError(f"{where}: limits.{key} must be a number, one number per joint or a table of them, "
                         f"got {value!r}")
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        arr = np.full(len(names), float(arr))
    if arr.shape != (len(names),):
        raise RobotError(f"{where}: limits.{key} needs {len(names)} values (one per joint), got {arr.shape}")
    return dict(zip(names, arr, strict=True))


# the largest velocity (rad/s or m/s), acceleration (/s^2) and jerk (/s^3) limit a joint
# may have: far above any arm's (a Panda: 2.6, 20, 10^4; URDFs write 10^4 rad/s for "no
# limit", Baxter's head_pan), low enough for the arithmetic
LIMIT_MAX = {"velocity": 1e6, "acceleration": 1e9, "jerk": 1e12}


def _limits(model, overrides, where) -> dict:
    names = [model.names[i] for i in range(1, model.njoints)]
    lim = {
        "lower": np.array(model.lowerPositionLimit, dtype=float),
        "upper": np.array(model.upperPositionLimit, dtype=float),
        "velocity": np.array(model.velocityLimit, dtype=float),
        "acceleration": np.full(model.nq, DEFAULT_ACCELERATION),
        "jerk": np.full(model.nq, np.nan),  # from the acceleration limits below, unless given
    }
    unknown = sorted(set(overrides) - set(lim))
    if unknown:
        raise RobotError(f"{where}: unknown limit {unknown[0]!r} (known: lower, upper, velocity, acceleration, jerk)")
    for key, value in overrides.items():
        for joint, v in _per_joint(value, names, key, where).items():
            if isinstance(v, bool) or not isinstance(v, int | float | np.floating | np.integer):
                raise RobotError(f"{where}: limit {key} of joint {joint!r} must be a number, got {v!r}")
            lim[key][names.index(joint)] = float(v)
    for i, name in enumerate(names):
        if not (np.isfinite(lim["lower"][i]) and np.isfinite(lim["upper"][i]) and lim["lower"][i] < lim["upper"][i]):
            raise RobotError(f"{where}: joint {name!r} has no finite position limits "
                             f"[{lim['lower'][i]}, {lim['upper'][i]}]")
        if not np.isfinite(lim["jerk"][i]):
            lim["jerk"][i] = lim["acceleration"][i] / DEFAULT_JERK_RAMP
        for key in ("velocity", "acceleration", "jerk"):
            if not (np.isfinite(lim[key][i]) and 0 < lim[key][i] <= LIMIT_MAX[key]):
                raise RobotError(f"{where}: joint {name!r} needs a positive {key} limit of at most "
                                 f"{LIMIT_MAX[key]:g}, got {lim[key][i]}")
    return lim


def _inner_limits(lower, upper) -> tuple[np.ndarray, np.ndarray]:
    """Limits moved inward by ``HOME_INSET`` of each bounded joint's range (a default
    home should not sit on a limit); unbounded joints stay unbounded."""
    lower, upper = np.asarray(lower, dtype=float), np.asarray(upper, dtype=float)
    inset = np.where(np.isfinite(upper - lower), HOME_INSET * (upper - lower), 0.0)
    return lower + inset, upper - inset


def _home(model, home, lim, where) -> np.ndarray:
    if home is None:  # the neutral pose, inside the limits (Robot checks its self-collision)
        return np.clip(pin.neutral(model), *_inner_limits(lim["lower"], lim["upper"]))
    q = np.asarray(home, dtype=float)
    if q.shape != (model.nq,):
        raise RobotError(f"{where}: home needs {model.nq} values, got {q.shape}")
    if np.any(q < lim["lower"]) or np.any(q > lim["upper"]):
        raise RobotError(f"{where}: home pose {q.tolist()} is outside the joint limits")
    return q
