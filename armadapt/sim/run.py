"""Run files: what a simulated (or recorded) session did, for metrics and playback.

An NPZ with the time series (``t``, ``q``, ``qd``, ``phase``, ``motion``,
``status``, ``hand``, ``hand_obs``, ``separation``), the replans (``replan_t``,
``prediction_points``, ``plan_weights``, ``plan_motion``), the learned ``goals``, and a
JSON ``header`` (scene, mode, seed, robot, motion files, status names, metrics,
armadapt version). Written atomically.
"""

from __future__ import annotations

import json
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .._io import atomic_path
from ..errors import RunFileError

FORMAT_NAME = "armadapt.run"
FORMAT_VERSION = 1
FINITE = ("t", "q", "qd", "phase", "replan_t", "plan_weights")  # what was commanded or planned is never NaN
INTEGER = ("motion", "status", "plan_motion")
SERIES = ("t", "q", "qd", "phase", "motion", "status", "hand", "hand_obs", "separation")
REPLANS = ("replan_t", "prediction_points", "plan_weights", "plan_motion")


@dataclass
class Run:
    """A session: ``header`` (dict) and ``arrays`` (name -> numpy array)."""

    header: dict
    arrays: dict = field(default_factory=dict)

    @property
    def metrics(self) -> dict:
        return self.header.get("metrics", {})

    @property
    def mode(self) -> str:
        return self.header.get("mode", "")

    def __getitem__(self, name: str) -> np.ndarray:
        return self.arrays[name]

    def status_names(self) -> list[str]:
        return list(self.header.get("status_names", []))

    def save(self, path) -> Path:
        """Write the run file atomically."""
        header = json.dumps(self.header, allow_nan=True)
        with atomic_path(path, "run file") as tmp:
            with open(tmp, "wb") as handle:
                np.savez_compressed(handle, header=np.array(header), **self.arrays)
        return Path(path)

    @classmethod
    def load(cls, path) -> Run:
        """Read and check a run file; any problem is a :class:`RunFileError`."""
        path = Path(path)
        try:
            with np.load(path, allow_pickle=False) as archive:
                files = set(archive.files)
                if "header" not in files:
                    raise RunFileError(f"{path}: not an armadapt run file (no header)")
                header = json.loads(str(archive["header"]))
                arrays = {k: archive[k] for k in files if k != "header"}
        except RunFileError:
            raise
        except FileNotFoundError:
            raise RunFileError(f"{path}: run file not found") from None
        except (OSError, EOFError, ValueError, zipfile.BadZipFile, json.JSONDecodeError, TypeError,
                UnicodeDecodeError) as exc:
            raise RunFileError(f"{path}: not a readable run file ({type(exc).__name__}: {exc})") from None
        except RecursionError:
            raise RunFileError(f"{path}: not a readable run file (its header is nested too deeply)") from None
        except MemoryError:
            raise RunFileError(f"{path}: not a readable run file (an array claims more memory than there is)") from None
        if not isinstance(header, dict):
            raise RunFileError(f"{path}: not a readable run file (its header is a {type(header).__name__}, "
                               "not a table)")
        if header.get("format") != FORMAT_NAME:
            raise RunFileError(f"{path}: format must be {FORMAT_NAME!r}, got {header.get('format')!r}")
        if header.get("version") != FORMAT_VERSION:
            raise RunFileError(f"{path}: unsupported run file version {header.get('version')!r}")
        missing = [k for k in SERIES + REPLANS if k not in arrays]
        if missing:
            raise RunFileError(f"{path}: missing array {missing[0]!r}")
        n = len(arrays["t"])
        for key in SERIES:
            if len(arrays[key]) != n:
                raise RunFileError(f"{path}: {key} has {len(arrays[key])} rows, t has {n}")
        for key in REPLANS[1:]:
            if len(arrays[key]) != len(arrays["replan_t"]):
                raise RunFileError(f"{path}: {key} has {len(arrays[key])} rows, replan_t has {len(arrays['replan_t'])}")
        for key, ndim in (("t", 1), ("phase", 1), ("q", 2), ("qd", 2), ("hand", 2), ("replan_t", 1),
                          ("plan_weights", 2), ("plan_motion", 1)):
            if arrays[key].ndim != ndim:
                raise RunFileError(f"{path}: {key} must have {ndim} dimension{'s' if ndim > 1 else ''}, "
                                   f"got shape {arrays[key].shape}")
        _check_values(path, arrays)
        return cls(header, arrays)


def _check_values(path, arrays: dict) -> None:
    """Kinds and values: numbers everywhere, whole numbers for indices, finite commands,
    plans and clocks (markers may be NaN: unseen), time that does not go backwards."""
    for key in SERIES + REPLANS:
        a = arrays[key]
        if a.dtype.kind not in ("iu" if key in INTEGER else "iuf") and not (key in INTEGER and a.size == 0):
            raise RunFileError(f"{path}: {key} must be {'whole numbers' if key in INTEGER else 'numbers'}, "
                               f"got dtype {a.dtype}")
        if key in FINITE and not np.all(np.isfinite(a)):
            row = int(np.argwhere(~np.isfinite(a))[0][0])
            raise RunFileError(f"{path}: {key} has a NaN or infinite entry (row {row})")
    for key in ("t", "replan_t"):
        if np.any(np.diff(arrays[key]) < 0):
            raise RunFileError(f"{path}: {key} goes backwards (row {int(np.argmax(np.diff(arrays[key]) < 0)) + 1})")
