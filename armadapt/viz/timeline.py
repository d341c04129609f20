"""Keyframe animation of meshcat scene nodes, built from arrays in one go.

meshcat's own ``meshcat.animation.Animation`` stores one Python dict per key, which
for a minute of a run at 100 Hz and a few dozen nodes is hundreds of thousands of
dicts and megabytes of msgpack. A :class:`Timeline` holds whole tracks as arrays and
lowers each track the way three.js's ``AnimationClip.parse`` also accepts: flat
``times`` and ``values`` typed arrays (float32, msgpack extension 0x17, which the
meshcat viewer decodes into ``Float32Array``). Times are in seconds (clip ``fps`` 1).

Transforms are ``.position`` (vector3, linear) and ``.quaternion`` (x, y, z, w,
slerp) tracks; visibility is a ``.visible`` boolean track (held until the next key),
for which only the changes are stored.
"""

from __future__ import annotations

import numpy as np
import umsgpack

FLOAT32_EXT = 0x17


def _f32(values) -> umsgpack.Ext:
    return umsgpack.Ext(FLOAT32_EXT, np.ascontiguousarray(values, dtype=np.float32).tobytes())


def quaternions_xyzw(rotations: np.ndarray) -> np.ndarray:
    """Unit quaternions (..., 4) as (x, y, z, w) of rotation matrices (..., 3, 3).

    Shepperd's method: pick the largest of ``w, x, y, z`` from the trace and the
    diagonal, then the other three from the off-diagonal sums and differences; the
    sign is normalised to ``w >= 0`` so that consecutive keys slerp the short way.
    """
    r = np.asarray(rotations, dtype=float)
    m00, m11, m22 = r[..., 0, 0], r[..., 1, 1], r[..., 2, 2]
    trace = m00 + m11 + m22
    candidates = np.stack([trace, m00, m11, m22], axis=-1)
    pick = np.argmax(candidates, axis=-1)
    q = np.empty(r.shape[:-2] + (4,))
    s = np.sqrt(np.maximum(1.0 + 2.0 * np.take_along_axis(candidates, pick[..., None], -1)[..., 0] - trace,
                           1e-300)) * 2.0  # s = 4 * (largest component)
    d10, d01 = r[..., 1, 0], r[..., 0, 1]
    d20, d02 = r[..., 2, 0], r[..., 0, 2]
    d21, d12 = r[..., 2, 1], r[..., 1, 2]
    choices = [
        (d21 - d12, d02 - d20, d10 - d01, s * s / 4),  # w largest
        (s * s / 4, d01 + d10, d02 + d20, d21 - d12),  # x largest
        (d01 + d10, s * s / 4, d12 + d21, d02 - d20),  # y largest
        (d02 + d20, d12 + d21, s * s / 4, d10 - d01),  # z largest
    ]
    for k, (x, y, z, w) in enumerate(choices):
        mask = pick == k
        q[mask] = np.stack([x[mask], y[mask], z[mask], w[mask]], axis=-1) / s[mask, None]
    q *= np.where(q[..., 3:4] < 0, -1.0, 1.0)
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def change_keys(times: np.ndarray, flags: np.ndarray) -> tuple[np.ndarray, list[bool]]:
    """The keys of a held (step) track: the first sample and every change."""
    flags = np.asarray(flags, dtype=bool)
    keep = np.concatenate([[True], flags[1:] != flags[:-1]]) if len(flags) else np.zeros(0, bool)
    return np.asarray(times)[keep], [bool(v) for v in flags[keep]]


class Timeline:
    """Tracks per scene path; ``lower()`` gives the ``set_animation`` command.

    Paths are relative to ``root``, the visualizer's own path (``/meshcat`` for
    ``meshcat.Visualizer()``), as in ``vis[path]``.
    """

    def __init__(self, times, root: str = "/meshcat"):
        self.times = np.asarray(times, dtype=float)
        self.root = root.rstrip("/")
        self._tracks: dict[str, list[dict]] = {}

    def _add(self, path: str, track: dict) -> None:
        self._tracks.setdefault(path, []).append(track)

    def transform(self, path: str, positions, quaternions=None) -> None:
        """One key per time: ``positions`` (F, 3) in m, ``quaternions`` (F, 4) x, y, z, w."""
        positions = np.asarray(positions, dtype=float)
        if positions.shape != (len(self.times), 3):
            raise ValueError(f"{path}: positions must be ({len(self.times)}, 3), got {positions.shape}")
        self._add(path, {"name": ".position", "type": "vector3", "times": _f32(self.times),
                         "values": _f32(positions)})
        if quaternions is not None:
            self._add(path, {"name": ".quaternion", "type": "quaternion", "times": _f32(self.times),
                             "values": _f32(quaternions)})

    def visible(self, path: str, flags, times=None) -> None:
        """Visibility held between changes; ``flags`` per ``times`` (default: the timeline's)."""
        times = self.times if times is None else np.asarray(times, dtype=float)
        key_times, values = change_keys(times, flags)
        self._add(path, {"name": ".visible", "type": "boolean", "times": _f32(key_times), "values": values})

    @property
    def paths(self) -> list[str]:
        return list(self._tracks)

    def tracks(self, path: str) -> list[dict]:
        return self._tracks[path]

    def lower(self, play: bool = True) -> dict:
        duration = float(self.times[-1]) if len(self.times) else 0.0
        return {
            "type": "set_animation",
            "path": "",
            # every clip needs its own uuid: three.js's AnimationMixer reuses the property
            # bindings of an earlier clip with the same uuid (meshcat sends none)
            "animations": [{"path": f"{self.root}/{path.strip('/')}",
                            "clip": {"uuid": f"armadapt-clip-{i}", "fps": 1, "name": "default",
                                     "duration": duration, "tracks": tracks}}
                           for i, (path, tracks) in enumerate(self._tracks.items())],
            "options": {"play": play, "repetitions": 1},
        }
