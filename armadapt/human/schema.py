"""What a saved human model (``armadapt.human`` JSON, :meth:`HumanPredictor.save`) may
hold: every field's kind and range, checked before anything is built from it, so a
broken or edited file is one error naming the field instead of NaN forecasts later.

A schema is a nested structure: a dict is a JSON object with exactly those keys (keys
in ``OPTIONAL`` may be missing: files saved before they existed), ``[item]`` a list of
``item``, and a leaf one of :class:`~armadapt.checks.Num`,
:class:`~armadapt.checks.Int`, :class:`Matrix`; the ranges of the filter, the goal
mixture and the arm are their constructors' own (``RANGES``). Lower bounds
of scales (noise, widths, lengths) are physical floors, not zero: a filter with 1e-300
m of measurement noise or an arm 1e-300 m long loads but forecasts nonsense.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..checks import DISTANCE_MAX, TIME_MAX, Int, Num
from ..errors import InputError
from .arm import ARM_RANGES
from .goals import IncrementalGMM
from .kalman import HandFilter


@dataclass(frozen=True)
class Matrix:
    """A finite matrix of ``shape``, symmetric positive definite, entries at most ``most``."""

    shape: tuple[int, int]
    most: float


COUNT = Int(0)
PROB = Num(0.0, 1.0)
COORD = Num(-DISTANCE_MAX, DISTANCE_MAX)

SCHEMA = {
    "format": str, "version": Int(1, 1),
    "goals": [{"id": COUNT, "mean": [COORD], "cov": Matrix((3, 3), DISTANCE_MAX**2), "support": Num(0.0, 1e12),
               "born": COUNT, "dwell_total": Num(0.0, 1e12), "dwell_count": COUNT}],
    "gmm": {"n_points": COUNT, "next_id": COUNT, **IncrementalGMM.RANGES},
    "transitions": {"history": Int(1, 100), "beta": Num(1e-9, 1e6),
                    "tables": [{"past": [COUNT], "count": COUNT, "probs": {str: PROB}}]},
    "arm": ARM_RANGES,
    "shoulder": [COORD],
    "history": [COUNT],
    "reach_timing": {"info": Matrix((2, 2), 1e12), "vec": [Num(-1e12, 1e12)], "n": COUNT},
    "filter": HandFilter.RANGES,
    "calibration": {"lead": Num(0.01, 60.0), "every": Num(1e-3, TIME_MAX), "target": Num(0.01, 1.0),
                    "window": Int(1, 10**6), "particles": Int(1, 10**5), "misses": [COORD],
                    "margin": Num(0.0, DISTANCE_MAX)},
}
OPTIONAL = {"arm", "shoulder", "calibration"}
NULLABLE = {"shoulder"}
LENGTHS = {"goals.mean": 3, "shoulder": 3, "reach_timing.vec": 2}


def problems(doc) -> str | None:
    """The first thing wrong with ``doc`` as a human model, or None."""
    return _check(doc, SCHEMA, "")


def _check(value, schema, where: str) -> str | None:
    here = where or "the model"
    if isinstance(schema, dict):
        return _check_object(value, schema, where)
    if isinstance(schema, list):
        if not isinstance(value, list):
            return f"{here} must be a list, got {type(value).__name__}"
        length = LENGTHS.get(_generic(where))
        if length is not None and len(value) != length:
            return f"{here} must have {length} entries, got {len(value)}"
        for k, item in enumerate(value):
            found = _check(item, schema[0], f"{where}[{k}]")
            if found:
                return found
        return None
    if schema is str:
        return None if isinstance(value, str) else f"{here} must be a string, got {value!r}"
    if isinstance(schema, Matrix):
        return _check_matrix(value, schema, here)
    if isinstance(value, bool) or not isinstance(value, int | float):
        return f"{here} must be a number, got {value!r}"
    try:
        schema.check(value, here)
    except InputError as exc:
        return str(exc)
    return None


def _check_object(value, schema: dict, where: str) -> str | None:
    here = where or "the model"
    if not isinstance(value, dict):
        return f"{here} must be an object, got {type(value).__name__}"
    if str in schema:  # a map of free keys to one kind
        for key, item in value.items():
            found = _check(item, schema[str], f"{where}.{key}" if where else key)
            if found:
                return found
        return None
    for key in value:
        if key not in schema:
            return f"{here}: unknown key {key!r}"
    for key, kind in schema.items():
        name = f"{where}.{key}" if where else key
        if key not in value:
            if not where and key in OPTIONAL:
                continue
            return f"{name} is missing"
        if value[key] is None and not where and key in NULLABLE:
            continue
        found = _check(value[key], kind, name)
        if found:
            return found
    return None


def _check_matrix(value, schema: Matrix, here: str) -> str | None:
    if not (isinstance(value, list) and all(isinstance(row, list) for row in value)) or any(
            isinstance(x, bool) or not isinstance(x, int | float) for row in value for x in row):
        return f"{here} must be a {schema.shape[0]} x {schema.shape[1]} matrix of numbers"
    m = np.array(value, dtype=float) if len({len(r) for r in value}) <= 1 else None
    if m is None or m.shape != schema.shape:
        return f"{here} must be a {schema.shape[0]} x {schema.shape[1]} matrix of numbers"
    if not np.all(np.isfinite(m)) or np.abs(m).max() > schema.most:
        return f"{here} must be finite with entries at most {schema.most:g}"
    if not np.allclose(m, m.T, rtol=1e-6, atol=1e-12) or np.linalg.eigvalsh(0.5 * (m + m.T))[0] <= 0:
        return f"{here} must be symmetric positive definite"
    return None


def _generic(where: str) -> str:
    """``goals[3].mean`` -> ``goals.mean``: the schema path without list indices."""
    out, skip = [], False
    for ch in where:
        if ch == "[":
            skip = True
        elif ch == "]":
            skip = False
        elif not skip:
            out.append(ch)
    return "".join(out)
