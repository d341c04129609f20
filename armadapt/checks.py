"""Checks of numeric parameters: finite, of the right kind, inside a range.

Every public constructor checks its numbers with these, so a bad value is an
:class:`~armadapt.errors.InputError` that names the parameter, its range and the value,
at the call that passed it, instead of a NaN command many cycles later.

The upper bounds are generous physical ones, far beyond any real use, that keep the
arithmetic of the online path meaningful:

- ``DISTANCE_MAX``: distances and margins (m); a workcell is a few metres across;
- ``TIME_MAX``: durations, timeouts and budgets (s), one day;
- ``COUNT_MAX``: counts of samples, iterations, particles.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass

import numba

from .errors import InputError

DISTANCE_MAX = 100.0  # m
TIME_MAX = 86_400.0  # s
COUNT_MAX = 1_000_000


@numba.njit(cache=True, nogil=True)
def all_finite(x) -> bool:  # pragma: no cover - compiled
    """Whether every element of the float vector ``x`` is finite (the control cycle's
    check: ``np.sum`` of a handed-over plan, through numpy's dispatch, took 27 us in a
    1 kHz loop whose caches had not seen it for 50 ms)."""
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


def _where(name: str, owner: str) -> str:
    return f"{owner}: {name}" if owner else name


def number(value, name: str, *, low: float | None = None, high: float | None = None, low_open: bool = False,
           high_open: bool = False, owner: str = "") -> float:
    """``value`` as a finite float in ``[low, high]`` (``(low, ...`` with ``low_open``,
    ``..., high)`` with ``high_open``); anything else is an InputError naming ``name``
    (and ``owner``, the class or function it was given to)."""
    where = _where(name, owner)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{where} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise InputError(f"{where} must be a finite number, got {value!r}")
    too_low = low is not None and (x <= low if low_open else x < low)
    too_high = high is not None and (x >= high if high_open else x > high)
    if too_low or too_high:
        left = "(" if low_open else "["
        right = ")" if high_open else "]"
        span = f"{left}{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}{right}"
        raise InputError(f"{where} must be in {span}, got {value!r}")
    return x


def integer(value, name: str, *, low: int | None = None, high: int | None = COUNT_MAX, owner: str = "") -> int:
    """``value`` as an int in ``[low, high]``: an integer, or a float with an integral
    value (``3.0``); ``True``/``False``, ``2.5``, NaN and strings are refused."""
    where = _where(name, owner)
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise InputError(f"{where} must be an integer, got {value!r}")
    if isinstance(value, numbers.Integral):
        n = int(value)
    else:
        x = float(value)
        if not (math.isfinite(x) and x.is_integer()):
            raise InputError(f"{where} must be an integer, got {value!r}")
        n = int(x)
    if (low is not None and n < low) or (high is not None and n > high):
        raise InputError(f"{where} must be an integer in [{'-inf' if low is None else low}, "
                         f"{'inf' if high is None else high}], got {value!r}")
    return n


def distance(value, name: str, *, positive: bool = False, owner: str = "") -> float:
    """A distance or margin in m: in ``[0, DISTANCE_MAX]`` (``(0, ...`` if ``positive``)."""
    return number(value, name, low=0.0, high=DISTANCE_MAX, low_open=positive, owner=owner)


def duration(value, name: str, *, positive: bool = False, owner: str = "") -> float:
    """A time span in s: in ``[0, TIME_MAX]`` (``(0, ...`` if ``positive``)."""
    return number(value, name, low=0.0, high=TIME_MAX, low_open=positive, owner=owner)


@dataclass(frozen=True)
class Num:
    """The range of a numeric field: a finite number in [low, high] (``low_open``: low
    excluded). Shared by a constructor's checks and the schema of its file."""

    low: float
    high: float
    low_open: bool = False

    def check(self, value, name: str, owner: str = "") -> float:
        return number(value, name, low=self.low, high=self.high, low_open=self.low_open, owner=owner)


@dataclass(frozen=True)
class Int:
    """The range of a whole-number field, [low, high]."""

    low: int
    high: int = 10**9

    def check(self, value, name: str, owner: str = "") -> int:
        return integer(value, name, low=self.low, high=self.high, owner=owner)


def fields(obj, ranges: dict, owner: str) -> None:
    """Check the attributes ``ranges`` names on ``obj`` and store them back as float/int
    (``object.__setattr__``, so frozen dataclasses work too)."""
    for name, spec in ranges.items():
        object.__setattr__(obj, name, spec.check(getattr(obj, name), name, owner))
