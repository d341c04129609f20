"""Solve budgets: wall-clock time on a robot, a modelled time in simulation.

A replan has ``seconds`` to give its answer. On a robot that is wall-clock time
(``"wall"``): a solve stops when the next SQP iteration, at the cost of the slowest one
so far, would not fit. In simulation that would make a run depend on the machine and
on its load, so the ``"modelled"`` clock charges every piece of work a fixed cost
instead (measured medians of this project's bench, see BENCHMARKS.md): the same scene,
mode and seed then give the identical run on any machine, while a solve still stops
about where it would on the robot.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..errors import InputError

CLOCKS = ("wall", "modelled")

# modelled seconds per piece of work: medians on the project's 2-core bench machine over
# the crossing bench's replans that deform or return (3 runs, 2026-12-17: problem 227-291
# us, evaluate 335-372, qp 355-385, starts 585-613)
MODELLED_COST = {
    "problem": 0.25e-3,  # the replan's problem set up (grids, spheres, pieces)
    "evaluate": 0.35e-3,  # a plan checked against every piece, with Jacobians
    "qp": 0.37e-3,  # one SQP step's rows assembled and its QP solved
    "starts": 0.6e-3,  # the candidate starts built and ranked
}


@dataclass
class Clock:
    """Counts one solve's time against its budget (see the module docstring)."""

    budget: float
    kind: str = "wall"

    def __post_init__(self):
        if self.kind not in CLOCKS:
            raise InputError(f"clock must be one of {CLOCKS}, got {self.kind!r}")
        self._start = time.perf_counter()
        self._modelled = 0.0
        self._iteration = 0.0  # the slowest SQP iteration so far (s)
        self._tick = self._start

    def charge(self, what: str, count: float = 1.0) -> None:
        """Book ``count`` pieces of work ``what`` (only the modelled clock counts them)."""
        self._modelled += MODELLED_COST[what] * count

    def elapsed(self) -> float:
        if self.kind == "modelled":
            return self._modelled
        return time.perf_counter() - self._start

    def iteration_done(self) -> None:
        """Mark the end of one SQP iteration (its cost predicts the next one's)."""
        now = time.perf_counter()
        if self.kind == "wall":
            self._iteration = max(self._iteration, now - self._tick)
        else:
            self._iteration = MODELLED_COST["evaluate"] + MODELLED_COST["qp"]
        self._tick = now

    def iteration_started(self) -> None:
        self._tick = time.perf_counter()

    def has_time(self, iterations: float = 1.0) -> bool:
        """Whether ``iterations`` more SQP iterations fit in the budget."""
        per = self._iteration or (MODELLED_COST["evaluate"] + MODELLED_COST["qp"])
        return self.elapsed() + iterations * per <= self.budget

    def wall(self) -> float:
        """Real seconds since the solve started (reported, never decided on in simulation)."""
        return time.perf_counter() - self._start
