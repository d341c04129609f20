"""Online spatial deformation: new ProMP weights that keep every link clear (eq. (2)).

:class:`SpatialDeformer` re-solves eq. (2) of :mod:`armadapt.adapt.problem` at every
replan, from the plan being executed, by sequential quadratic programming. At iterate
``w_k``, in the step ``dw`` (:mod:`armadapt.adapt.qp`)::

    min  (w_k + dw - mu_w)^T D (w_k + dw - mu_w) + price * tau
    s.t. every constraint piece's rows (limits, continuity, goal: exact; clearance:
         linearised, with the shared elastic slack tau >= 0)
         |dw_i| <= trust_i                (trust region, rad per weight)

The objective is quadratic, so the QP predicts it exactly; only the clearance is
nonlinear. A step is accepted if it lowers the violation, or keeps the plan feasible and
lowers the objective (a filter); otherwise the trust region shrinks. It grows when an
accepted step reached its edge and the clearance came out at least half as good as
predicted. A run stops when it is feasible and the next step would gain almost
nothing, when the trust region has collapsed, or at the budget.

One replan:

1. The taught motion from here, ``P(mu_w)`` (closed form: continuity, and the goal),
   is where a plan returns once the person has gone. If the executed plan is safe and
   already equal to it: ``"clear"``, a cheap check and no solve. That motion moves with
   the phase: a safe plan within ``RETURN_SNAP`` of it is replaced by it where that is
   safe too (one more check, no solve).
2. A safe executed plan that is not: the SQP from it, with a first trust region that
   reaches ``P(mu_w)``: with nothing in the way its first step lands there, else it pulls
   the plan back as far as the linearised margin allows.
3. An unsafe one: candidate starts (:mod:`armadapt.adapt.starts`: the executed and
   previous plans, the taught motion, the demonstrations, detours of the joints that
   move the blocked link), ranked cheaply; the SQP runs from the best, then from the
   start farthest from every plan a run has ended on, of those ranked within the margin
   of the best left (the ranking's estimate is coarse, and starts it ranks alike often
   stall in one place: on the obstacle bench, two demonstrations stalled where three
   lower-ranked ones cleared in one iteration; 115 of 118 cases cleared, against 112
   taking them in rank order), until one converges safe or the budget is spent, or two
   of them have stalled on the same obstruction (in the same or the next window, the
   same body of the arm or the same part of the person, about as deep): the person is
   where no start leads around. The best plan found wins.

Outcomes (``Deformation.status``): ``"clear"`` (the given weights keep the margin and are
already optimal: returned unchanged), ``"deformed"`` (new weights: around the person, or
back toward the taught motion), ``"infeasible"`` (no plan can keep the margin: the arm is
already inside it, the person is at the goal the motion must reach, or every start
stalled there; the best plan found is returned), or ``"budget"`` (time ran out first).
``min_clearance`` is always the checked lower bound for the returned plan, never an
estimate; ``taught`` says whether that plan is the taught motion from here (a "clear"
result may keep a deformation that is still in force).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import checks
from ..errors import InputError
from ..obstacle import ObstacleSet
from .budget import CLOCKS, Clock
from .continuity import ACCELERATION_TOL
from .goal import REST_SPEED, Goal, demonstrated_tolerance
from .obstacles import exempt_pairs
from .problem import DeformationProblem, Evaluation, inverse_objective_matrix, objective_matrix
from .qp import StepQP
from .self_collision import self_pairs
from .starts import candidates, ranked

GOAL_DEFAULT = "demonstrated"
STALL = 0.05  # an unsafe run that lowers its violation by less than this share ...
AGREE = 0.35  # two stalled runs this close in depth (share), one body or part, one window: one obstruction
STALL_WINDOW = 2  # ... over this many iterations has stalled
LINEAR_SLACK = 1e-3  # rad or rad/s of limits, continuity or goal violation compared as none
SAFE_REFUSALS = 2  # refused steps after which a safe plan is kept for this replan
UNCHANGED = 1e-3  # rad: plans this close on every remaining phase are the same plan (1 mm at 1 m)
# rad: a safe plan this close to the taught motion from here is replaced by it where that
# is safe too (see SpatialDeformer._snapped); farther, the SQP pulls it back
RETURN_SNAP = 1e-2


@dataclass(frozen=True)
class Deformation:
    """Result of :meth:`SpatialDeformer.solve` (see the module docstring)."""

    weights: np.ndarray
    min_clearance: float
    status: str
    iterations: int
    solve_time: float
    objective: float = float("nan")
    start: str = "given"
    taught: bool = False  # the plan returned is the taught motion from here (to UNCHANGED rad)

    @property
    def safe(self) -> bool:
        return self.status in ("clear", "deformed")


@dataclass(frozen=True)
class _Run:
    best: Evaluation
    iterations: int
    converged: bool
    stalled: bool


class SpatialDeformer:
    """Whole-arm spatial deformation of a ProMP around predicted human spheres.

    ``margin`` (m) is kept on the robot model given (its capsules). ``covariance``:
    "diag" (the paper's default) or "full". ``position_tol`` (rad), ``velocity_tol``
    (rad/s) and ``acceleration_tol`` (rad/s^2) bound the jump at the current phase. ``trust_region`` (rad) is the first
    step bound per weight. ``time_budget`` (s) and ``max_iterations`` bound a solve, and
    a safe plan gets at most ``polish`` iterations to lower its objective in one replan,
    ending early, before taking it, when the best step would gain less than
    ``gain_tolerance`` of what any plan could still remove from the objective (the next
    replan goes on from it: eq. (2) is re-solved at every replan);
    ``clock``: "wall" (on a robot) or "modelled" (simulation: deterministic, see
    :mod:`armadapt.adapt.budget`). ``goal_tolerance``: ``"demonstrated"`` (default: every
    motion ends where its demonstrations end, within their spread and at most 1 cm at
    the tool, see :func:`~armadapt.adapt.goal.demonstrated_tolerance`), a number (rad,
    every joint), or None (the paper's free end). The goal is the ``goal`` passed to
    :meth:`solve`, else the ProMP's mean end. ``hold`` (s): the arm rests at the end of
    the motion for that long, kept clear too. ``obstacles`` (the cell's static shapes)
    are kept ``obstacle_margin`` away; the robot's self-collision pairs keep
    ``self_margin`` (m; None: not checked), or no less than the demonstrations do
    (:mod:`~armadapt.adapt.self_collision`).
    """

    def __init__(self, robot, promp, margin: float = 0.10, covariance: str = "diag", n_waypoints: int = 30,
                 n_limit_samples: int = 64, position_tol: float = 1e-4, velocity_tol: float = 1e-3,
                 acceleration_tol: float = ACCELERATION_TOL,
                 trust_region: float = 0.3, max_iterations: int = 40, time_budget: float = 0.01,
                 clock: str = "wall", init_from_demos: bool = True, rows_per_window: int = 2,
                 full_reg: float = 0.05, restarts: int = 4, polish: int = 1, gain_tolerance: float = 0.02,
                 hold: float = 0.0,
                 goal_tolerance: float | str | None = GOAL_DEFAULT, obstacles=(), obstacle_margin: float = 0.02,
                 self_margin: float | None = 0.01):
        if tuple(promp.joint_names) != tuple(robot.joint_names):
            raise InputError(f"the ProMP's joints {list(promp.joint_names)} are not the robot's "
                             f"{list(robot.joint_names)}")
        who = "SpatialDeformer"
        margin = checks.distance(margin, "margin", owner=who)
        time_budget = checks.duration(time_budget, "time_budget", positive=True, owner=who)
        trust_region = checks.number(trust_region, "trust_region", low=0.0, low_open=True, high=1e3, owner=who)
        n_waypoints = checks.integer(n_waypoints, "n_waypoints", low=2, high=1000, owner=who)
        n_limit_samples = checks.integer(n_limit_samples, "n_limit_samples", low=2, owner=who)
        position_tol = checks.number(position_tol, "position_tol", low=0.0, high=1.0, owner=who)
        velocity_tol = checks.number(velocity_tol, "velocity_tol", low=0.0, high=1.0, owner=who)
        acceleration_tol = checks.number(acceleration_tol, "acceleration_tol", low=0.0, high=100.0, owner=who)
        max_iterations = checks.integer(max_iterations, "max_iterations", low=1, owner=who)
        rows_per_window = checks.integer(rows_per_window, "rows_per_window", low=1, high=1000, owner=who)
        full_reg = checks.number(full_reg, "full_reg", low=0.0, high=1e6, owner=who)
        restarts = checks.integer(restarts, "restarts", low=1, high=1000, owner=who)
        polish = checks.integer(polish, "polish", low=1, high=1000, owner=who)
        gain_tolerance = checks.number(gain_tolerance, "gain_tolerance", low=0.0, high=1.0, owner=who)
        hold = checks.duration(hold, "hold", owner=who)
        obstacle_margin = checks.distance(obstacle_margin, "obstacle_margin", owner=who)
        if self_margin is not None:
            self_margin = checks.distance(self_margin, "self_margin", owner=who)
        if clock not in CLOCKS:
            raise InputError(f"clock must be one of {CLOCKS}, got {clock!r}")
        if not (goal_tolerance is None or goal_tolerance == GOAL_DEFAULT):
            if isinstance(goal_tolerance, str):
                raise InputError(f"goal_tolerance must be >= 0 rad, {GOAL_DEFAULT!r} or None, got {goal_tolerance!r}")
            goal_tolerance = checks.number(goal_tolerance, "goal_tolerance (rad)", low=0.0, high=2 * np.pi,
                                           owner=who)
        self.robot, self.promp, self.margin = robot, promp, float(margin)
        self.covariance = covariance
        self.d_matrix = objective_matrix(promp, covariance, full_reg)
        self.d_inverse = inverse_objective_matrix(self.d_matrix)
        self.scale = np.sqrt(np.diag(promp.sigma_w))
        h_scaled = 2.0 * self.scale[:, None] * self.d_matrix * self.scale[None, :]
        self.qp = StepQP(h_scaled, self.scale)
        self.options = dict(n_waypoints=n_waypoints, n_limit_samples=n_limit_samples, position_tol=position_tol,
                            velocity_tol=velocity_tol, acceleration_tol=acceleration_tol,
                            rows_per_window=rows_per_window)
        self.trust_region = float(trust_region)
        self.max_iterations = int(max_iterations)
        self.time_budget, self.clock = float(time_budget), clock
        self.init_from_demos = bool(init_from_demos) and len(promp.demo_weights) > 0
        self.restarts = restarts
        self.polish = polish
        self.gain_tolerance = float(gain_tolerance)  # relative: a smaller gain ends the polish
        self.hold = float(hold)
        self.goal_tolerance = goal_tolerance
        self.mean_goal = promp.mean(np.array([1.0]))[0]
        self._taught_end = np.abs(promp.mean_velocity(np.array([1.0]))[0])  # rad per unit phase
        self._tolerances: dict[bytes, np.ndarray] = {}
        self._goals: dict[tuple[bytes, float], Goal] = {}  # Goal pieces by (goal, phase rate)
        self.previous: np.ndarray | None = None  # the last plan this deformer returned
        self.obstacles = obstacles if isinstance(obstacles, ObstacleSet) else ObstacleSet(obstacles)
        self.obstacle_margin = float(obstacle_margin)
        self.exempt = exempt_pairs(robot, promp, self.obstacles, self.obstacle_margin)
        self.self_pairs = None
        if self_margin is not None:
            self.self_pairs = self_pairs(robot, promp, float(self_margin), n_waypoints)

    # ------------------------------------------------------------ problem
    def goal_tolerances(self, goal) -> np.ndarray | None:
        """Per-joint goal tolerance (rad) this deformer keeps for ``goal``; None: free end."""
        if self.goal_tolerance is None:
            return None
        if self.goal_tolerance != GOAL_DEFAULT:
            return np.full(self.promp.n_joints, float(self.goal_tolerance))
        key = np.asarray(goal, dtype=float).tobytes()
        if key not in self._tolerances:
            self._tolerances[key] = demonstrated_tolerance(self.robot, self.promp, goal)
        return self._tolerances[key]

    def problem(self, phase, weights, prediction, phase_rate, goal=None) -> DeformationProblem:
        """The nonlinear problem this deformer solves for one replan."""
        if not (np.isfinite(phase_rate) and phase_rate > 0):
            raise InputError(f"phase_rate must be positive, got {phase_rate}")
        if goal is None:
            goal = self.mean_goal
        obstacles = (self.obstacles, self.obstacle_margin, self.exempt) if len(self.obstacles) else None
        return DeformationProblem(self.robot, self.promp, self.d_matrix, self.margin, phase, weights, prediction,
                                  phase_rate, hold=self.hold, goal=self._goal_piece(goal, phase_rate),
                                  obstacles=obstacles, self_pairs=self.self_pairs, d_inverse=self.d_inverse,
                                  **self.options)

    def _goal_piece(self, goal, phase_rate: float) -> Goal | None:
        """The goal piece for ``goal`` at ``phase_rate`` (it depends on nothing else: kept
        across replans); None for the free end."""
        if self.goal_tolerance is None:
            return None
        goal = np.asarray(goal, dtype=float)
        key = (goal.tobytes(), float(phase_rate))
        if key not in self._goals:
            if len(self._goals) > 64:  # a caller that changes its rate continuously
                self._goals.clear()
            self._goals[key] = Goal(self.promp, goal, self.goal_tolerances(goal),
                                    self._taught_end + REST_SPEED / phase_rate)
        return self._goals[key]

    # -------------------------------------------------------------- solve
    def solve(self, phase: float, weights, prediction, phase_rate: float, goal=None) -> Deformation:
        """New weights for the rest of the motion; see the module docstring. ``goal``
        (joint positions, rad) is where the motion must end (default: the mean end)."""
        clock = Clock(self.time_budget, self.clock)
        prob = self.problem(phase, weights, prediction, phase_rate, goal)
        given = prob.evaluate(prob.given, jacobian=True)
        clock.charge("problem")
        clock.charge("evaluate")
        if prob.phase >= 1.0 - 1e-9:  # the motion is over: nothing left to change
            result = self._result(prob, given, "clear" if given.feasible else "infeasible", 0, clock, "given")
        elif given.feasible and not given.inside_now:
            result = self._keep_or_return(prob, given, clock)
        else:
            result = self._deform(prob, given, clock)
        self.previous = result.weights
        return result

    def _keep_or_return(self, prob: DeformationProblem, given: Evaluation, clock: Clock) -> Deformation:
        """A safe plan: unchanged if it is the taught motion from here, else pulled back."""
        home = prob.returned()
        if _same_plan(prob, given.weights, home, RETURN_SNAP):
            snapped = self._snapped(prob, given, home, clock)
            if _same_plan(prob, snapped.weights, given.weights):
                return self._result(prob, snapped, "clear", 0, clock, "given")
            if snapped is not given:
                return self._result(prob, snapped, "deformed", 0, clock, "returned")
        # a trust region that reaches the taught motion: with nothing in the way the first
        # step lands on it (the QP's minimiser), else as close as the linearised margin allows
        reach = np.clip(np.abs(home - given.weights), 0.1 * self.trust_region, 4.0 * self.trust_region)
        run = self._sqp(prob, given, clock, np.where(prob.active, reach, 0.0))
        moved = run.best is not given and not _same_plan(prob, run.best.weights, given.weights)
        returned = moved and _same_plan(prob, run.best.weights, home)
        return self._result(prob, run.best, "deformed" if moved else "clear", run.iterations, clock,
                            "returned" if returned else "given")

    def _snapped(self, prob: DeformationProblem, given: Evaluation, home: np.ndarray, clock: Clock) -> Evaluation:
        """The taught motion from here itself, where it keeps every piece (for a safe plan
        within ``RETURN_SNAP`` of it); else the plan as given.

        The taught motion from here moves with the phase: the continuation nearest to
        ``mu_w`` of a plan that continues an earlier one is not that plan (it moves by
        ``(I - K E)`` of the plan's offset from ``mu_w`` as the equalities ``E`` move with
        the phase). Kept unchanged at every replan, a plan returned to it drifted away (on
        a Kinova after the person had left, by 0.04-1.3 mrad per replan) until it was
        "deformed" again, and the SQP pulled it part of the way back: the status went
        executing, deformed, executing with nobody there (11 changes in 3.4 s)."""
        if _same_plan(prob, given.weights, home, 1e-9):  # the same but for rounding: kept as given
            return given
        snapped = prob.evaluate(home, near=given, trust=np.zeros_like(home))
        clock.charge("evaluate")
        return snapped if snapped.feasible and not snapped.inside_now else given

    def _deform(self, prob: DeformationProblem, given: Evaluation, clock: Clock) -> Deformation:
        """An unsafe plan: SQP from the ranked starts until one converges safe."""
        if self._goal_blocked(prob) or not self._linear_pieces_feasible(prob, given):
            return self._result(prob, given, "infeasible", 0, clock, "given")
        options = candidates(prob, given, self.previous, self.init_from_demos)
        starts = ranked(prob, given, options)
        clock.charge("starts")
        best, best_start, iterations, runs, stalled = given, "given", 0, 0, True
        stuck: list[tuple[int, int, int, float]] = []  # where each stalled run was stuck
        # the arm is inside the margin now: no plan is safe; the best start only clears
        # what it can of the rest of the path
        tries = 1 if given.inside_now else max(self.restarts, 1)
        left = list(starts)  # the starts not tried
        ended: list[np.ndarray] = []  # the plans the runs ended on
        while left and runs < tries:
            start = left.pop(_farthest(prob, left, ended) if ended else 0)
            if runs and not clock.has_time(2.0):
                break
            first = given if start.name == "given" else prob.evaluate(start.weights, jacobian=True)
            clock.charge("evaluate")
            run = self._sqp(prob, first, clock)
            runs += 1
            ended.append(run.best.weights)
            iterations += run.iterations
            stalled &= run.stalled
            if _better(run.best, best):
                best, best_start = run.best, start.name
            if best.feasible:  # safe: the next replans go on lowering its objective from here
                break
            if run.stalled:  # two starts stuck on one obstruction: a third would be too
                stuck.append(_stuck_at(prob, run.best))
                if _agree(stuck):
                    break
        if best.feasible and not best.inside_now:
            status = "deformed"
        elif best.inside_now or stalled:
            status = "infeasible"
        else:
            status = "budget"
        return self._result(prob, best, status, iterations, clock, best_start)

    def _linear_pieces_feasible(self, prob: DeformationProblem, given: Evaluation) -> bool:
        """Whether some plan meets the limits, continuity and goal together (one QP without
        a trust region, when the given plan breaks one of them: so near the end of a motion
        that ended up off its goal, the arm can no longer arrive within the limits)."""
        linear = [p for p in prob.pieces if p is not prob.link_clearance]
        if all(given.states[p.name].violation <= 0.0 for p in linear):
            return True
        trust = np.where(prob.active, 1e3, 0.0)
        rows = [p.rows(given.states[p.name], trust) for p in linear]
        step = self.qp.solve(np.zeros(len(given.weights)), rows, trust, prob.active, 0.0, exact=True)
        return step is not None

    def _goal_blocked(self, prob: DeformationProblem) -> bool:
        """Whether the person is where the motion must end when it gets there: the arm
        at the goal is inside the margin of the spheres due at the end of the motion by
        more than the goal tolerance can move it (2 cm)."""
        if prob.goal is None:
            return False
        path = prob.path
        end = self.robot.capsule_clearance.nearest(prob.goal.goal[None], path.centers[-1:], path.radii[-1:], 1,
                                                  False, path.activation, path.groups.take([-1]))
        return bool(end.min - self.margin < -0.02)

    def _sqp(self, prob: DeformationProblem, current: Evaluation, clock: Clock, trust=None) -> _Run:
        """Trust-region SQP from ``current`` (first trust region ``trust``, rad per weight;
        default ``trust_region``) until converged, stalled or out of budget. A safe plan
        takes at most ``polish`` steps and has its steps refused at most twice."""
        best = current
        trust = np.where(prob.active, self.trust_region, 0.0) if trust is None else np.array(trust, dtype=float)
        iterations, converged, stalled, polished, refused = 0, False, False, 0, 0
        history = [current.violation]  # violation after each iteration, while unsafe
        while (iterations < self.max_iterations and clock.has_time() and polished < self.polish
               and refused < SAFE_REFUSALS):
            clock.iteration_started()
            iterations += 1
            rows = prob.rows(current, self.qp.reach(trust))
            step = self.qp.solve(prob.objective_gradient(current.weights), rows, trust, prob.active,
                                 current.clearance_violation + 0.05)
            clock.charge("qp")
            if step is None:
                trust *= 0.5
                stalled = trust.max() < 1e-4
                clock.iteration_done()
                if stalled:
                    break
                continue
            if _stationary(current, step, trust):
                stalled = True  # the linearised problem itself sees no way out: another start might
                clock.iteration_done()
                break
            gain = current.objective - prob.objective(current.weights + step.dw)  # exact: f is quadratic
            if current.feasible and gain < self._enough(prob, current):
                converged = True  # safe, and the best step left gains almost nothing: no need to take it
                clock.iteration_done()
                break
            # the last polish step of a safe plan ends the run whatever comes out (a safe
            # candidate is the answer, an unsafe one is refused): its rows are never built
            was_safe = current.feasible
            last = was_safe and polished + 1 >= self.polish
            candidate = prob.evaluate(current.weights + step.dw, jacobian=not last, near=current, trust=trust)
            clock.charge("evaluate")
            if _accept(candidate, current):
                predicted = current.clearance_violation - step.tau
                actual = current.clearance_violation - candidate.clearance_violation
                reached = np.max(np.abs(step.dw) / np.maximum(trust, 1e-12)) > 0.95
                if reached and (predicted <= 1e-6 or actual >= 0.5 * predicted):
                    trust = np.minimum(trust * 2.0, 4.0 * self.trust_region)
                current = candidate
                best = current if _better(current, best) else best
            else:
                trust *= 0.4
                stalled = trust.max() < 1e-4
            converged = current.feasible and gain < self._enough(prob, current)
            polished += int(current.feasible and current is candidate)
            refused += int(was_safe and current is not candidate)
            history.append(current.violation)
            # unsafe and hardly closing in over the last two iterations: a local minimum
            # of the violation, where another start does better than more iterations
            stalled = stalled or (not current.feasible and len(history) > STALL_WINDOW
                                  and history[-1] > (1.0 - STALL) * history[-1 - STALL_WINDOW])
            clock.iteration_done()
            if converged or stalled:
                break
        return _Run(best, iterations, converged, stalled and not best.feasible)

    def _enough(self, prob: DeformationProblem, current: Evaluation) -> float:
        """The least objective gain worth a step: ``gain_tolerance`` of what any plan could
        still remove from ``current``'s objective (at least of 1, a squared standard deviation)."""
        return self.gain_tolerance * max(prob.reducible(current.objective), 1.0)

    def _result(self, prob: DeformationProblem, ev: Evaluation, status: str, iterations: int, clock: Clock,
                start: str) -> Deformation:
        weights = ev.weights.copy()
        weights.setflags(write=False)
        taught = _same_plan(prob, weights, prob.returned())
        return Deformation(weights, ev.min_clearance(), status, iterations, clock.wall(), ev.objective, start,
                           taught)


def _stationary(current: Evaluation, step, trust: np.ndarray) -> bool:
    """An unsafe plan where the QP's best step, not held back by the trust region, still
    leaves almost all of the clearance violation (and nothing else is violated): a
    stationary point of the linearised violation, where more iterations do not help."""
    if current.feasible or current.violation > current.clearance_violation:
        return False
    inside = np.max(np.abs(step.dw) / np.maximum(trust, 1e-12)) < 0.95
    return inside and step.tau >= (1.0 - STALL) * current.clearance_violation


def _linear_excess(ev: Evaluation) -> float:
    """The linear pieces' violation beyond ``LINEAR_SLACK`` (what the QP's accuracy and
    the weight-dependent between-sample pads leave over a step: not worth a refusal)."""
    return max(ev.linear_violation - LINEAR_SLACK, 0.0)


def _accept(candidate: Evaluation, current: Evaluation) -> bool:
    """Filter acceptance: the linear pieces first (less of their violation, never more),
    then less violation, or still feasible with a lower objective."""
    if abs(_linear_excess(candidate) - _linear_excess(current)) > 1e-6:
        return _linear_excess(candidate) < _linear_excess(current)
    if candidate.violation < current.violation - 1e-6:
        return True
    return candidate.feasible and current.feasible and candidate.objective < current.objective


def _better(a: Evaluation, b: Evaluation) -> bool:
    """``a`` is a better answer than ``b``: it keeps the limits, continuity and goal
    better (a plan that breaks them to gain clearance is no answer: the arm would not
    arrive); as well, less violation, or as safe and cheaper."""
    if abs(_linear_excess(a) - _linear_excess(b)) > 1e-9:
        return _linear_excess(a) < _linear_excess(b)
    if a.violation < b.violation - 1e-9:
        return True
    return a.violation <= b.violation + 1e-9 and a.objective < b.objective


def _farthest(prob: DeformationProblem, left: list, ended: list) -> int:
    """Index in ``left`` of the start to try next: of those ranked within the margin of
    the best left (the ranking's estimate is coarse: one bounding ball per forecast
    step), the one farthest from every plan a run has ended on (its largest weight
    difference to the nearest of them)."""
    band = [k for k, s in enumerate(left) if s.score <= left[0].score + prob.margin]
    live = prob.active
    ends = np.array(ended)[:, live]
    gap = [float(np.abs(ends - left[k].weights[live]).max(axis=1).min()) for k in band]
    return band[int(np.argmax(gap))]


def _stuck_at(prob: DeformationProblem, ev: Evaluation) -> tuple[int, int, int, float]:
    """(window, body, part of the person, slack in m) of the deepest margin violation of
    a stalled run's best plan (part -1: not known)."""
    pc = ev.clearance.path
    window, body = np.unravel_index(int(np.argmin(pc.slack)), pc.slack.shape)
    sphere = int(pc.sphere[window, body, 0])  # a window's spheres: per forecast step, part-major
    path = prob.path
    part = (sphere // path.groups.size) % path.n_parts if sphere >= 0 else -1
    return int(window), int(body), int(part), float(pc.slack[window, body])


def _agree(stuck: list[tuple[int, int, int, float]]) -> bool:
    """Whether two different starts stalled on the same obstruction: in the same or the
    next window, the same body of the arm or the same part of the person, as deep within
    ``AGREE`` of each other."""
    for k, (wa, ba, pa, sa) in enumerate(stuck):
        for wb, bb, pb, sb in stuck[:k]:
            same = ba == bb or (pa == pb and pa >= 0)
            if same and abs(wa - wb) <= 1 and abs(sa - sb) <= AGREE * max(abs(sa), abs(sb)):
                return True
    return False


def _same_plan(prob: DeformationProblem, a, b, tolerance: float = UNCHANGED) -> bool:
    """Whether two plans' joint positions agree to ``tolerance`` rad at every phase the
    limits are checked at (64 from the current phase to the end): ``|Phi (a - b)|``.

    (Compared weight by weight, a weight whose basis function reaches the remaining
    phases with its tail alone made plans "different" whose positions agreed to 6 urad:
    on a Kinova the projection onto the taught motion from here moved such a weight by
    25 mrad.)"""
    diff = (np.asarray(a, dtype=float) - np.asarray(b, dtype=float)).reshape(prob.nq, -1)
    return bool(np.abs(prob.limits.phi @ diff.T).max() <= tolerance)
