"""Reading and validating demonstration files.

Three formats hold recorded joint trajectories:

- CSV with a header ``time,<joint names...>`` and one row per sample;
- NPZ with arrays ``t`` (T,), ``q`` (T, D) and ``joint_names`` (D,);
- ROS 1 bags (``.bag``) and ROS 2 bags (a folder, ``.db3`` or ``.mcap``) with
  ``sensor_msgs/JointState`` messages, read with ``rosbags`` (no ROS install).

Columns are reordered to the requested joint order. Every violation (time not
strictly increasing, NaN/inf, a missing joint, a position outside the joint limits) is
a :class:`DemoError` naming the file, the line or message index and the joint.
"""

from __future__ import annotations

import csv
import math
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DemoError

#: Tolerance (rad or m) on joint limits: recorded positions may sit on the limit.
LIMIT_TOLERANCE = 1e-6


@dataclass(frozen=True, eq=False)
class Demo:
    """One demonstration: times ``t`` (T,) in s, positions ``q`` (T, D), joint names."""

    t: np.ndarray
    q: np.ndarray
    joint_names: tuple[str, ...]
    source: str = "<memory>"
    labels: tuple[str, ...] | None = None  # where each sample is in its file ("line 7"), for messages

    def where(self, i: int) -> str:
        """Where sample ``i`` is, as its file says it: "line 7" in a CSV, else "sample 5"."""
        return self.labels[i] if self.labels is not None else f"sample {i}"

    def __post_init__(self):
        t = np.array(self.t, dtype=float).reshape(-1)
        q = np.array(self.q, dtype=float)
        if q.ndim == 1:
            q = q[:, None]
        names = tuple(self.joint_names)
        if q.shape != (len(t), len(names)):
            raise DemoError(f"{self.source}: q has shape {q.shape}, expected ({len(t)}, {len(names)})")
        if self.labels is not None and len(self.labels) != len(t):
            raise DemoError(f"{self.source}: {len(self.labels)} sample labels for {len(t)} samples")
        _check_samples(t, q, names, self.source, lambda i: f"sample {i}" if self.labels is None else self.labels[i])
        t.setflags(write=False)
        q.setflags(write=False)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "joint_names", names)

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def phase(self) -> np.ndarray:
        """This demo's own normalised phase ``(t - t_0) / (t_end - t_0)`` in [0, 1]."""
        return (self.t - self.t[0]) / (self.t[-1] - self.t[0])


def load_demos(
    paths: Iterable | str | Path,
    joint_names: Sequence[str] | None = None,
    *,
    robot=None,
    topic: str | None = None,
) -> list[Demo]:
    """Read demonstration files and validate them.

    ``joint_names``: the joints to keep, in this order (default: the robot's joints if
    ``robot`` is given, else the first file's columns). ``robot``: anything with
    ``joint_names``, ``lower`` and ``upper``; positions must lie inside its limits.
    ``topic``: the JointState topic of a bag with several.
    """
    if isinstance(paths, str | Path):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise DemoError("no demonstration files given")
    if joint_names is None and robot is not None:
        joint_names = robot.joint_names
    demos = []
    for path in paths:
        demo = read_demo(path, joint_names, topic=topic)
        if joint_names is None:
            joint_names = demo.joint_names
        if robot is not None:
            check_limits(demo, robot)
        demos.append(demo)
    return demos


def read_demo(path: str | Path, joint_names: Sequence[str] | None = None, topic: str | None = None) -> Demo:
    """Read one demonstration file, keeping ``joint_names`` in that order."""
    path = Path(path)
    if not path.exists():
        raise DemoError(f"{path}: file not found")
    suffix = path.suffix.lower()
    if suffix == ".csv":
        t, q, names, row_name = _read_csv(path)
    elif suffix == ".npz":
        t, q, names, row_name = _read_npz(path)
    elif suffix in (".bag", ".db3", ".mcap") or path.is_dir():
        t, q, names, row_name = _read_bag(path, joint_names, topic)
    else:
        raise DemoError(f"{path}: unknown demonstration format {suffix!r} (use .csv, .npz, .bag or a ROS 2 bag)")
    q, names = _select_joints(q, names, joint_names, path)
    _check_samples(t, q, names, str(path), row_name)
    return Demo(t, q, names, str(path), tuple(row_name(i) for i in range(len(t))))


def check_limits(demo: Demo, robot) -> None:
    """Raise :class:`DemoError` at the first sample outside the robot's joint limits."""
    index = {name: i for i, name in enumerate(robot.joint_names)}
    for j, name in enumerate(demo.joint_names):
        if name not in index:
            raise DemoError(f"{demo.source}: joint {name!r} is not a joint of the robot {list(robot.joint_names)}")
        lo, hi = float(robot.lower[index[name]]), float(robot.upper[index[name]])
        col = demo.q[:, j]
        bad = np.flatnonzero((col < lo - LIMIT_TOLERANCE) | (col > hi + LIMIT_TOLERANCE))
        if len(bad):
            i = int(bad[0])
            raise DemoError(
                f"{demo.source}: {demo.where(i)} (time {demo.t[i]:.6g} s): joint {name!r} = {col[i]:.6g} "
                f"is outside its limits [{lo:.6g}, {hi:.6g}]"
            )


# ------------------------------------------------------------------ validation
def _check_samples(t: np.ndarray, q: np.ndarray, names, where: str, row_name) -> None:
    if len(t) < 2:
        raise DemoError(f"{where}: a demonstration needs at least 2 samples, got {len(t)}")
    if len(set(names)) != len(names):
        dup = sorted({n for n in names if list(names).count(n) > 1})
        raise DemoError(f"{where}: joint names appear twice: {dup}")
    bad_t = np.flatnonzero(~np.isfinite(t))
    if len(bad_t):
        raise DemoError(f"{where}: {row_name(int(bad_t[0]))}: time is {t[bad_t[0]]}")
    bad_q = np.argwhere(~np.isfinite(q))
    if len(bad_q):
        i, j = (int(v) for v in bad_q[0])
        raise DemoError(f"{where}: {row_name(i)}: joint {names[j]!r} is {q[i, j]}")
    steps = np.diff(t)
    bad_step = np.flatnonzero(steps <= 0)
    if len(bad_step):
        i = int(bad_step[0]) + 1
        raise DemoError(
            f"{where}: {row_name(i)}: time {t[i]:.9g} s is not after the previous sample's {t[i - 1]:.9g} s "
            "(time must be strictly increasing)"
        )


def _select_joints(q: np.ndarray, names, wanted, path: Path):
    names = tuple(names)
    if wanted is None:
        return q, names
    wanted = tuple(wanted)
    index: dict[str, int] = {}
    for i, name in enumerate(names):
        index.setdefault(name, i)
    missing = [name for name in wanted if name not in index]
    if missing:
        raise DemoError(f"{path}: joint {missing[0]!r} is missing (the file has {list(names)})")
    return q[:, np.array([index[name] for name in wanted], dtype=np.intp)], wanted


# --------------------------------------------------------------------- readers
def _read_csv(path: Path):
    try:
        with open(path, newline="", encoding="utf-8-sig") as handle:  # a byte-order mark is not the header
            rows = list(csv.reader(handle))
    except UnicodeDecodeError:
        raise DemoError(f"{path}: not a text CSV file") from None
    except OSError as exc:
        raise DemoError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except csv.Error as exc:
        raise DemoError(f"{path}: malformed CSV ({exc})") from None
    if not rows or not rows[0]:
        raise DemoError(f"{path}: empty file (expected a header 'time,<joint names>')")
    header = [cell.strip() for cell in rows[0]]
    if header[0].lower() != "time":
        raise DemoError(f"{path}: line 1: the first column must be 'time', got {header[0]!r}")
    names = header[1:]
    if not names or any(not n for n in names):
        raise DemoError(f"{path}: line 1: the header needs a name for every joint column, got {header}")
    values = []
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not cell.strip() for cell in row):
            continue
        if len(row) != len(header):
            raise DemoError(f"{path}: line {line_no}: {len(row)} values, the header has {len(header)} columns")
        parsed = []
        for col, cell in enumerate(row):
            try:
                if "_" in cell:  # Python reads "1_0" as 10; a CSV number has no digit separators
                    raise ValueError(cell)
                value = float(cell)
            except ValueError:
                what = "time" if col == 0 else f"joint {header[col]!r}"
                raise DemoError(f"{path}: line {line_no}: {what}: {cell!r} is not a number") from None
            if not math.isfinite(value):
                what = "time" if col == 0 else f"joint {header[col]!r}"
                raise DemoError(f"{path}: line {line_no}: {what} is {cell.strip()}")
            parsed.append(value)
        values.append((line_no, parsed))
    if not values:
        raise DemoError(f"{path}: no samples after the header")
    lines = [line for line, _ in values]
    data = np.array([row for _, row in values])
    return data[:, 0], data[:, 1:], names, lambda i: f"line {lines[i]}"


def _read_npz(path: Path):
    try:
        with np.load(path, allow_pickle=False) as archive:
            missing = [key for key in ("t", "q", "joint_names") if key not in archive.files]
            if missing:
                raise DemoError(f"{path}: missing array {missing[0]!r} (an NPZ demo holds t, q and joint_names)")
            t, q, names = archive["t"], archive["q"], archive["joint_names"]
    except (zipfile.BadZipFile, OSError, ValueError, EOFError, TypeError) as exc:
        raise DemoError(f"{path}: not a readable NPZ file ({type(exc).__name__}: {exc})") from None
    except MemoryError:
        raise DemoError(f"{path}: not a readable NPZ file (an array claims more memory than there is)") from None
    if t.ndim != 1 or not np.issubdtype(t.dtype, np.number):
        raise DemoError(f"{path}: t must be a 1-D numeric array, got shape {t.shape} dtype {t.dtype}")
    if names.ndim != 1 or names.dtype.kind not in "US":
        raise DemoError(f"{path}: joint_names must be a 1-D array of strings")
    names = [str(n) for n in names]
    if not np.issubdtype(q.dtype, np.number) or q.shape != (len(t), len(names)):
        raise DemoError(f"{path}: q must be numeric with shape ({len(t)}, {len(names)}), got {q.shape}")
    return t.astype(float), q.astype(float), names, lambda i: f"sample {i}"


JOINT_STATE = "sensor_msgs/msg/JointState"


def _read_bag(path: Path, wanted, topic: str | None):
    try:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore
    except ImportError:  # pragma: no cover - rosbags is a dependency
        raise DemoError(f"{path}: reading ROS bags needs the 'rosbags' package") from None
    # a storage file inside a rosbag2 folder is read with its metadata; a lone one (an
    # .mcap from `armadapt export` or Foxglove) by itself
    in_folder = path.suffix.lower() in (".db3", ".mcap") and (path.parent / "metadata.yaml").is_file()
    bag_path = path.parent if in_folder else path
    try:
        with AnyReader([bag_path], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
            conns = _joint_state_connections(reader, path, topic)
            stamps, rows, names = [], [], None
            for index, (conn, bag_time, raw) in enumerate(reader.messages(connections=conns)):
                msg: Any = reader.deserialize(raw, conn.msgtype)  # sensor_msgs/msg/JointState
                msg_names = [str(n) for n in msg.name]
                if len(msg.position) != len(msg_names):
                    raise DemoError(
                        f"{path}: message {index}: {len(msg_names)} joint names but {len(msg.position)} positions"
                    )
                if names is None:
                    names = list(wanted) if wanted is not None else msg_names
                lookup = dict(zip(msg_names, msg.position, strict=True))
                missing = [n for n in names if n not in lookup]
                if missing:
                    raise DemoError(f"{path}: message {index}: joint {missing[0]!r} is missing (it has {msg_names})")
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                stamps.append(stamp if stamp > 0 else bag_time * 1e-9)
                rows.append([float(lookup[n]) for n in names])
    except DemoError:
        raise
    except Exception as exc:  # rosbags raises many types for broken bags
        raise DemoError(f"{path}: cannot read ROS bag ({type(exc).__name__}: {exc})") from None
    if not rows:
        raise DemoError(f"{path}: the JointState topic has no messages")
    return np.array(stamps), np.array(rows), names, lambda i: f"message {i}"


def _joint_state_connections(reader, path: Path, topic: str | None):
    conns = [c for c in reader.connections if c.msgtype == JOINT_STATE]
    topics = sorted({c.topic for c in conns})
    if topic is not None:
        conns = [c for c in conns if c.topic == topic]
        if not conns:
            raise DemoError(f"{path}: no sensor_msgs/JointState topic {topic!r} (JointState topics: {topics})")
    elif not topics:
        raise DemoError(f"{path}: no sensor_msgs/JointState topic in this bag")
    elif len(topics) > 1:
        raise DemoError(f"{path}: several JointState topics {topics}: choose one with --topic")
    return conns
