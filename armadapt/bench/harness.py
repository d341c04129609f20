"""Timing helpers and the result table of one bench section."""

from __future__ import annotations

import gc
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Timing:
    """Wall-clock times of repeated calls, in seconds."""

    samples: np.ndarray

    @property
    def median(self) -> float:
        return float(np.median(self.samples))

    @property
    def p99(self) -> float:
        return float(np.percentile(self.samples, 99))

    @property
    def n(self) -> int:
        return len(self.samples)


def measure(fn: Callable[[], object], repeats: int, warmup: int = 3, inner: int = 1) -> Timing:
    """Time ``fn`` ``repeats`` times (each sample = ``inner`` calls, divided)."""
    for _ in range(warmup):
        fn()
    samples = np.empty(repeats)
    enabled = gc.isenabled()
    gc.disable()
    try:
        for i in range(repeats):
            start = time.perf_counter()
            for _ in range(inner):
                fn()
            samples[i] = (time.perf_counter() - start) / inner
    finally:
        if enabled:
            gc.enable()
    return Timing(samples)


def cpu_ticks(path: str = "/proc/stat") -> tuple[int, int] | None:
    """``(stolen, total)`` CPU time of the whole machine since boot, in clock ticks, from
    the ``cpu`` line of ``path`` (``/proc/stat``: user, nice, system, idle, iowait, irq, softirq,
    steal; guest time is already counted in user); None where there is no such file or
    line."""
    try:
        with open(path, encoding="ascii") as handle:
            fields = handle.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu" or len(fields) < 9 or not all(v.isdigit() for v in fields[1:9]):
        return None
    ticks = [int(v) for v in fields[1:9]]
    return ticks[7], sum(ticks)


class StealMeter:
    """The share of the machine's CPU time the hypervisor gave to other guests (steal)
    while a block ran: ``with StealMeter() as steal: ...`` then ``steal.share`` (0..1, or
    None where the kernel does not report it). A virtual CPU that is not running cannot
    meet a deadline, whatever the code does: a timing measured under steal says so."""

    def __init__(self, path: str = "/proc/stat") -> None:
        self.share: float | None = None
        self._path = path
        self._start: tuple[int, int] | None = None

    def __enter__(self) -> StealMeter:
        self._start = cpu_ticks(self._path)
        return self

    def __exit__(self, *exc) -> None:
        end = cpu_ticks(self._path)
        if self._start is not None and end is not None and end[1] > self._start[1]:
            self.share = (end[0] - self._start[0]) / (end[1] - self._start[1])


def fmt_time(seconds: float) -> str:
    if seconds < 1e-3:
        return f"{seconds * 1e6:.1f} us"
    if seconds < 1.0:
        return f"{seconds * 1e3:.2f} ms"
    return f"{seconds:.2f} s"


@dataclass
class Section:
    """Rows of (what, value, target, verdict) and free-form notes."""

    title: str
    rows: list[tuple[str, str, str, str]] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def add(self, what: str, value: str, target: str = "", ok: bool | None = None) -> None:
        verdict = "" if ok is None else ("yes" if ok else "**no**")
        self.rows.append((what, value, target, verdict))

    def add_timing(self, what: str, timing: Timing, target: float | None = None, stat: str = "median") -> None:
        value = f"median {fmt_time(timing.median)}, p99 {fmt_time(timing.p99)} (n={timing.n})"
        measured = timing.median if stat == "median" else timing.p99
        if target is None:
            self.add(what, value)
        else:
            self.add(what, value, f"{stat} < {fmt_time(target)}", measured < target)

    def markdown(self) -> str:
        lines = [f"## {self.title}", "", "| measurement | result | target | met |", "|---|---|---|---|"]
        lines += [f"| {a} | {b} | {c} | {d} |" for a, b, c, d in self.rows]
        if self.notes:
            lines.append("")
            lines += [f"- {n}" for n in self.notes]
        return "\n".join(lines)
