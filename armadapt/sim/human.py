"""A simulated person doing a task over named goals: the stand-in for a real human.

The person works through a task given as steps, each a set of goals visited in free
order (the paper's task: ``[["D", "E"], ["B"], ["C"]]``, repeated). Between goals the
wrist follows a minimum-jerk profile (Flash & Hogan 1985) along a slightly curved path
(a sine bump perpendicular to the chord, mostly upward), with a duration that grows
with distance and varies log-normally. At a goal the hand stops a little off the goal
centre (parts lie in different places in a box), trembles slightly and stays for a
log-normal dwell time. A motion-capture marker sees it at 100-120 Hz with Gaussian
noise and dropouts (NaN) that come in short bursts.

The person may react to the robot: ``may_reach(goal, t) -> bool`` is asked before each
reach; while it says no, the person waits (the paper found that people wait rather
than evade).

This module shares no code with the predictor's motion model on purpose: it is the
independent ground truth (current goal, true future positions) tests score against.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class HumanParams:
    """Timing and noise of the simulated person (SI units)."""

    rate: float = 110.0  # Hz, marker rate
    rate_jitter: float = 0.1  # fraction of a sample period
    marker_noise: float = 0.005  # m, RMS of the 3-D marker error (std per axis: this / sqrt 3)
    dropout: float = 0.02  # fraction of samples lost
    dropout_burst: float = 3.0  # mean number of samples per dropout burst
    reach_base: float = 0.55  # s, reach duration = (base + per_metre * distance) * lognormal
    reach_per_metre: float = 1.0  # s/m
    reach_sigma: float = 0.12  # log-sd of the reach duration
    curvature: tuple[float, float] = (0.04, 0.16)  # bump height as a fraction of the distance
    placement: float = 0.008  # m, std per axis of where the hand stops around a goal
    tremor: float = 0.0015  # m, amplitude of the hand's motion while it dwells
    dwell: Mapping[str, float] = field(default_factory=dict)  # s, mean dwell per goal
    default_dwell: float = 0.6  # s
    dwell_sigma: float = 0.3  # log-sd of dwell times
    wait_step: float = 0.1  # s, how long a blocked person waits before looking again
    patience: float = 8.0  # s: after waiting this long the person reaches anyway
    # how this person moves and reacts (see armadapt.sim.people for the family)
    speed_skew: float = 1.0  # reach profile s(tau^skew): < 1 peaks early and lands slowly
    wiggle: float = 0.0  # second-harmonic path bend as a fraction of the distance (S-shaped paths)
    marker_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, marker from the wrist joint
    hesitation: float = 0.0  # chance that a reach stops part-way for a moment
    hesitation_time: float = 0.35  # s, mean length of such a stop
    reaction: str = "wait"  # blocked by the robot: "wait", "ignore" (reaches anyway), "evade" (pulls back)
    # the arm (None: the person is a hand alone); world frame, the person facing -x
    shoulder: tuple[float, float, float] | None = None  # m, the working arm's shoulder when seated upright
    upper_arm: float = 0.32  # m, shoulder to elbow
    forearm: float = 0.26  # m, elbow to wrist
    upper_arm_radius: float = 0.055  # m
    forearm_radius: float = 0.04  # m
    side: float = 1.0  # +1: the right arm (the elbow points to +y), -1: the left
    elbow_out: float = 0.5  # how far the elbow points sideways rather than down (pole mix)
    elbow_wobble: float = 0.25  # of the pole mix, slow variation over time
    lean_start: float = 0.85  # share of the arm's length beyond which the torso leans after the hand
    # the seated body (with a shoulder): torso capsule and head, leaning with the shoulder
    body: bool = True
    half_shoulders: float = 0.18  # m, from the working shoulder to the torso's axis
    torso_length: float = 0.45  # m, neck to seat
    torso_radius: float = 0.16  # m
    neck: float = 0.25  # m, torso top to head centre
    head_radius: float = 0.11  # m


@dataclass(frozen=True)
class Segment:
    """One piece of the timeline: a reach (``start != end``) or a dwell at ``goal``."""

    t0: float
    t1: float
    start: np.ndarray
    end: np.ndarray
    goal: str
    kind: str  # "reach", "dwell", "wait", "hesitate" (a stop part-way) or "evade" (a pull-back)
    bump: np.ndarray = field(default_factory=lambda: np.zeros(3))
    tremor_phase: np.ndarray = field(default_factory=lambda: np.zeros(3))
    skew: float = 1.0  # time warp of the reach profile
    wiggle: np.ndarray = field(default_factory=lambda: np.zeros(3))
    partial: bool = False  # a reach that stops short of its goal (a hesitation follows)

    def position(self, t: float, tremor: float = 0.0) -> np.ndarray:
        if self.kind in ("reach", "evade"):
            tau = min(max((t - self.t0) / (self.t1 - self.t0), 0.0), 1.0) ** self.skew
            s = tau**3 * (10 - 15 * tau + 6 * tau * tau)
            return (self.start + s * (self.end - self.start) + np.sin(np.pi * s) * self.bump
                    + np.sin(2 * np.pi * s) * self.wiggle)
        # smooth tremor that starts from zero, so the path stays continuous
        phase = 2 * np.pi * np.array([1.1, 1.7, 2.3]) * (t - self.t0) + self.tremor_phase
        return self.end + tremor * (np.sin(phase) - np.sin(self.tremor_phase))


class SimulatedHuman:
    """A person doing ``task`` over ``goals``; see the module docstring."""

    def __init__(self, goals: Mapping[str, Sequence[float]], task: Sequence[Sequence[str]],
                 params: HumanParams | None = None, rng=None, start: str | None = None,
                 may_reach: Callable[[str, float], bool] | None = None):
        self.goals = {k: np.asarray(v, dtype=float) for k, v in goals.items()}
        self.task = [list(step) for step in task]
        for step in self.task:
            for goal in step:
                if goal not in self.goals:
                    raise KeyError(f"task goal {goal!r} is not one of {sorted(self.goals)}")
        self.params = params or HumanParams()
        self.rng = np.random.default_rng(rng)
        self.may_reach = may_reach
        first = start or self.task[-1][0]
        p0 = self._stop_point(first)
        self.segments: list[Segment] = [self._dwell(0.0, first, p0)]
        self._plan: list[str] = []
        self._pending_goal: str | None = None
        self._waited = 0.0
        self.cycles_done = 0
        self._next_sample = 0.0
        self._dropping = False
        # the arm's own stream, spawned without drawing: the wrist's stays as it was without an arm
        self._arm_rng = np.random.default_rng(self.rng.bit_generator.seed_seq.spawn(1)[0])
        self._wobble_phase = self._arm_rng.uniform(0.0, 2 * np.pi, 2)

    # ---------------------------------------------------------------- timeline
    def _stop_point(self, goal: str) -> np.ndarray:
        return self.goals[goal] + self.rng.normal(0.0, self.params.placement, 3)

    def _dwell(self, t0: float, goal: str, point: np.ndarray, kind: str = "dwell", length: float | None = None):
        p = self.params
        if length is None:
            mean = p.dwell.get(goal, p.default_dwell)
            length = mean * np.exp(p.dwell_sigma * self.rng.standard_normal() - 0.5 * p.dwell_sigma**2)
        return Segment(t0, t0 + length, point, point, goal, kind, tremor_phase=self.rng.uniform(0, 2 * np.pi, 3))

    def _reach(self, t0: float, start: np.ndarray, goal: str) -> Segment:
        p = self.params
        end = self._stop_point(goal)
        chord = end - start
        dist = float(np.linalg.norm(chord))
        duration = (p.reach_base + p.reach_per_metre * dist) * np.exp(
            p.reach_sigma * self.rng.standard_normal() - 0.5 * p.reach_sigma**2)
        direction = chord / max(dist, 1e-9)
        up = np.array([0.0, 0.0, 1.0]) + 0.5 * self.rng.standard_normal(3)
        normal = up - (up @ direction) * direction
        normal /= max(np.linalg.norm(normal), 1e-9)
        bump = self.rng.uniform(*p.curvature) * dist * normal
        wiggle = np.zeros(3)
        if p.wiggle > 0.0:
            side = np.cross(direction, normal)
            wiggle = self.rng.uniform(-1.0, 1.0) * p.wiggle * dist * side
        return Segment(t0, t0 + duration, start, end, goal, "reach", bump, skew=p.speed_skew, wiggle=wiggle)

    def _with_hesitation(self, reach: Segment) -> list[Segment]:
        """``reach``, or (with chance ``hesitation``) the same reach stopping part-way for
        a moment, then going on to its goal."""
        p = self.params
        if p.hesitation <= 0.0 or self.rng.random() >= p.hesitation:
            return [reach]
        share = self.rng.uniform(0.3, 0.6)
        t_mid = reach.t0 + share * (reach.t1 - reach.t0)
        mid = reach.position(t_mid)
        first = Segment(reach.t0, t_mid, reach.start, mid, reach.goal, "reach", share * reach.bump, skew=reach.skew,
                        partial=True)
        pause = p.hesitation_time * np.exp(0.4 * self.rng.standard_normal() - 0.08)
        stop = Segment(t_mid, t_mid + pause, mid, mid, reach.goal, "hesitate",
                       tremor_phase=self.rng.uniform(0, 2 * np.pi, 3))
        rest = reach.t1 - t_mid
        second = Segment(t_mid + pause, t_mid + pause + rest, mid, reach.end, reach.goal, "reach",
                         (1.0 - share) * reach.bump, skew=reach.skew)
        return [first, stop, second]

    def _evasion(self, t0: float, here: np.ndarray, goal: str) -> Segment:
        """A blocked evasive person pulls the hand back toward the body (+x, up) and waits."""
        retreat = here + np.array([0.15, 0.0, 0.08]) + self.rng.normal(0.0, 0.02, 3)
        duration = 0.45 * np.exp(0.15 * self.rng.standard_normal())
        return Segment(t0, t0 + duration, here, retreat, goal, "evade")

    def _next_goal(self) -> str:
        """The next goal of the task; a new cycle starts when the plan runs out."""
        if not self._plan:
            for step in self.task:
                order = list(step)
                self.rng.shuffle(order)
                self._plan += order
        goal = self._plan.pop(0)
        if not self._plan:
            self.cycles_done += 1
        return goal

    def _extend(self, t: float) -> None:
        while self.segments[-1].t1 <= t:
            last = self.segments[-1]
            here = last.position(last.t1, self.params.tremor)  # each segment starts where the last ended
            if last.kind == "reach":
                self.segments.append(self._dwell(last.t1, last.goal, here))
                continue
            goal = self._pending_goal or self._next_goal()
            heeds = self.may_reach is not None and self.params.reaction != "ignore"
            if heeds and not self.may_reach(goal, last.t1):
                goal = self._alternative(goal, last.t1)
            if goal is None:
                if self.params.reaction == "evade" and last.kind not in ("evade", "wait"):
                    self.segments.append(self._evasion(last.t1, here, self._pending_goal or last.goal))
                else:
                    self.segments.append(self._dwell(last.t1, last.goal, here, "wait", self.params.wait_step))
                continue
            self._pending_goal = None
            self._waited = 0.0
            self.segments.extend(self._with_hesitation(self._reach(last.t1, here, goal)))

    def _alternative(self, blocked: str, t: float) -> str | None:
        """A blocked person takes another goal the task allows now (free order), or
        waits; after ``patience`` seconds of waiting they reach anyway."""
        for other in self._plan:
            if other in self._free_now() and self.may_reach(other, t):
                self._plan.remove(other)
                self._plan.insert(0, blocked)
                self._pending_goal = None
                return other
        self._pending_goal = blocked
        self._waited += self.params.wait_step
        if self._waited > self.params.patience:
            return blocked
        return None

    def _free_now(self) -> set[str]:
        """Goals of the task step the blocked goal belongs to (any order within a step)."""
        index = sum(len(step) for step in self.task) - len(self._plan) - 1  # the blocked goal's place
        count = 0
        for step in self.task:
            if index < count + len(step):
                return set(step)
            count += len(step)
        return set()

    def segment_at(self, t: float) -> Segment:
        """The timeline segment that contains time ``t``."""
        self._extend(t)
        for seg in reversed(self.segments):
            if seg.t0 <= t:
                return seg
        return self.segments[0]

    def position(self, t: float) -> np.ndarray:
        """True wrist position at time ``t`` (m)."""
        return self.segment_at(t).position(t, self.params.tremor)

    def target(self, t: float) -> str:
        """The goal the hand is reaching for or resting at, at time ``t``."""
        return self.segment_at(t).goal

    # -------------------------------------------------------------------- arm
    @property
    def has_arm(self) -> bool:
        return self.params.shoulder is not None

    def arm(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True (shoulder, elbow, wrist) at time ``t`` (m). The torso leans after a wrist
        beyond ``lean_start`` of the arm's length, carrying the shoulder horizontally
        (and a little down); the elbow solves the two-segment arm in the plane through
        the shoulder-wrist line and a pole that mixes down with the arm's side."""
        if not self.has_arm:
            raise ValueError("this simulated person has no arm (HumanParams.shoulder is None)")
        p = self.params
        wrist = self.position(t)
        seat = np.asarray(p.shoulder, dtype=float)
        reach = wrist - seat
        length = p.upper_arm + p.forearm
        excess = max(float(np.linalg.norm(reach)) - p.lean_start * length, 0.0)
        flat = np.array([reach[0], reach[1], 0.0])
        shoulder = seat + excess * (flat / max(float(np.linalg.norm(flat)), 1e-9) - np.array([0.0, 0.0, 0.3]))
        axis = wrist - shoulder
        d = min(max(float(np.linalg.norm(axis)), abs(p.upper_arm - p.forearm) + 1e-6), length - 1e-6)
        axis = axis / max(float(np.linalg.norm(axis)), 1e-9)
        along = (p.upper_arm**2 - p.forearm**2 + d * d) / (2.0 * d)
        off = np.sqrt(max(p.upper_arm**2 - along * along, 0.0))
        mix = p.elbow_out * (1.0 + p.elbow_wobble * np.sin(0.7 * t + self._wobble_phase[0]))
        pole = np.array([0.0, p.side * mix, -1.0])
        pole = pole - (pole @ axis) * axis
        pole /= max(float(np.linalg.norm(pole)), 1e-9)
        return shoulder, shoulder + along * axis + off * pole, wrist

    def body(self, t: float, shoulder=None) -> tuple[tuple[np.ndarray, np.ndarray, float],
                                                     tuple[np.ndarray, float]] | None:
        """True torso (bottom, top, radius) and head (centre, radius) at time ``t`` (m), or
        None without them: the torso's top and the head move with the leaning shoulder
        (``shoulder``: :meth:`arm`'s at ``t`` when the caller has it), its bottom stays on
        the seat."""
        p = self.params
        if not self.has_arm or not p.body:
            return None
        seat = np.asarray(p.shoulder, dtype=float)
        lean = (self.arm(t)[0] if shoulder is None else np.asarray(shoulder, dtype=float)) - seat
        top = seat - np.array([0.0, p.side * p.half_shoulders, 0.0])  # the person faces -x: right is +y
        bottom = top - np.array([0.0, 0.0, p.torso_length])
        top = top + lean
        return (bottom, top, p.torso_radius), (top + np.array([0.0, 0.0, p.neck]), p.head_radius)

    def arm_spheres(self, t: float, spacing: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
        """The true arm as dense spheres (centres (n, 3), radii (n,)) along the forearm
        and the upper arm, ``spacing`` m apart (their union is the limb capsules to within
        ``spacing^2 / (8 r)``); without the hand."""
        p = self.params
        shoulder, elbow, wrist = self.arm(t)
        out, radii = [], []
        for a, b, r in ((wrist, elbow, p.forearm_radius), (elbow, shoulder, p.upper_arm_radius)):
            n = max(int(np.ceil(np.linalg.norm(b - a) / spacing)), 1) + 1
            out.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
            radii.append(np.full(n, r))
        return np.concatenate(out), np.concatenate(radii)

    def observe_arm(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Wrist, elbow and shoulder markers at time ``t`` (each noisy or NaN when lost);
        the wrist is :meth:`observe`'s."""
        wrist = self.observe(t)
        shoulder, elbow, _ = self.arm(t)
        p = self.params
        marks = []
        for point in (elbow, shoulder):
            lost = self._arm_rng.random() < p.dropout
            noise = p.marker_noise / np.sqrt(3.0)
            marks.append(np.full(3, np.nan) if lost else point + self._arm_rng.normal(0.0, noise, 3))
        return wrist, marks[0], marks[1]

    def reaches(self, t_end: float | None = None) -> list[Segment]:
        """Every reach that has started (before ``t_end``)."""
        return [s for s in self.segments if s.kind == "reach" and (t_end is None or s.t0 < t_end)]

    # ----------------------------------------------------------------- sensing
    def sample_times(self, t_end: float) -> np.ndarray:
        """Marker sample times from the last one up to ``t_end`` (irregular)."""
        p = self.params
        out = []
        while self._next_sample <= t_end:
            out.append(self._next_sample)
            self._next_sample += (1.0 / p.rate) * (1.0 + p.rate_jitter * self.rng.uniform(-1.0, 1.0))
        return np.array(out)

    def observe(self, t: float) -> np.ndarray:
        """What the marker reports at time ``t``: noisy position, or NaN when lost."""
        p = self.params
        if self._dropping:
            self._dropping = self.rng.random() > 1.0 / p.dropout_burst
        else:
            start = p.dropout / (p.dropout_burst * max(1.0 - p.dropout, 1e-9))
            self._dropping = self.rng.random() < start
        if self._dropping:
            return np.full(3, np.nan)
        return self.marker(t) + self.rng.normal(0.0, p.marker_noise / np.sqrt(3.0), 3)

    def marker(self, t: float) -> np.ndarray:
        """Where the wrist marker truly is at time ``t`` (m): the wrist plus its offset."""
        return self.position(t) + np.asarray(self.params.marker_offset, dtype=float)

    @property
    def next_sample_time(self) -> float:
        """When the marker's next sample comes (s): where the stream goes on from."""
        return self._next_sample

    def stream(self, duration: float) -> tuple[np.ndarray, np.ndarray]:
        """Sample times (n,) and observations (n, 3) for the next ``duration`` seconds."""
        times = self.sample_times(self._next_sample + duration)
        return times, np.array([self.observe(t) for t in times]).reshape(-1, 3)


PAPER_TASK = (("D", "E"), ("B",), ("C",))
"""The paper's task: parts from boxes D and E in free order, assembly at B, delivery at C."""
