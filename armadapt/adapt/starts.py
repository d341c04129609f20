"""Structurally different plans to start the SQP from, built and ranked cheaply.

The problem is not convex: a link can pass an obstacle on either side, and an SQP
started on the wrong side stalls with the link still inside. The paper starts from the
demonstration that keeps the most distance; here the candidates are

- the executed plan ("given"), the previous replan's plan ("previous"), the taught motion
  from here ("returned", ``P(mu_w)``) and the demonstrations ("demo k");
- detours: for the pair (window, body) that violates the margin most, each of the
  ``n_joints`` joints that move the blocked link most (largest ``|dd/dq_i|``) is bumped
  both ways: toward the free side by what the linearised margin asks, and the other way
  around the sphere (far enough to pass it). A bump is a Gaussian over the basis
  centres around the blocked phase (width ``BUMP``), scaled so that the joint moves by
  the amplitude there.

Every candidate is moved to continue the executed plan exactly (and to end at the goal
when one is kept; :meth:`~armadapt.adapt.problem.DeformationProblem.matched`). They are
ranked by a cheap estimate of their violation on the windows the executed plan
violates: the distance of every blocked body at those waypoints to the bounding balls
of the forecast steps (one ball per step instead of 50 particles: conservative, and
fifty times cheaper), plus their joint-limit and goal violations; ties go to the lower
objective. A candidate that is the executed plan before matching (the previous
replan's plan often is) is left out: matching moves it only within the goal's
tolerance, and it runs into the same place. Of starts that are the same plan only the
best-ranked is kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .problem import DeformationProblem, Evaluation

BUMP = 0.15  # phase: width of a detour bump
MOST, LEAST = 1.5, 0.05  # rad: largest and smallest detour amplitude
SAME_START = 1e-3  # rad: starts this close on every weight that still matters are one start


@dataclass(frozen=True, eq=False)
class Start:
    name: str
    weights: np.ndarray
    score: float  # estimated violation (m-ish; 0 = looks safe)
    objective: float


def _worst_pair(prob: DeformationProblem, ev: Evaluation):
    """(phase, body, dd/dq (nq,), slack) of the most violated sample after the first window."""
    pc = ev.clearance.path
    slack = pc.slack.copy()
    slack[0] = np.inf
    j, b = np.unravel_index(np.argmin(slack), slack.shape)
    return prob.path.z_fine[pc.sample[j, b]], b, pc.jacobian[j, b, 0], float(slack[j, b])


def detours(prob: DeformationProblem, ev: Evaluation, n_joints: int = 3) -> list[tuple[str, np.ndarray]]:
    """Bumps of the joints that move the most violated link (module docstring)."""
    z, body, grad, slack = _worst_pair(prob, ev)
    if not np.all(np.isfinite(grad)) or np.max(np.abs(grad)) < 1e-9:
        return []
    need = max(-slack, 0.0) + prob.link_clearance.target_slack + 0.02
    around = need + 2.0 * (prob.margin + 0.1)  # to the far side of the sphere
    basis = prob.promp.basis
    shape = np.exp(-(((basis.centers - z) / BUMP) ** 2)) * prob.active[: prob.n_basis]
    shape /= max(float(basis(z) @ shape), 1e-9)  # the joint moves by the amplitude at z
    pull = grad.tolist()
    strongest = max(abs(g) for g in pull)
    out = []
    for i in np.argsort(-np.abs(grad))[:n_joints].tolist():
        if abs(pull[i]) < 0.1 * strongest:
            break
        for label, side, amount in (("near", 1.0, need), ("around", -1.0, around)):
            amplitude = side * math.copysign(min(max(amount / abs(pull[i]), LEAST), MOST), pull[i])
            w = ev.weights.copy()
            w[i * prob.n_basis:(i + 1) * prob.n_basis] += amplitude * shape
            out.append((f"detour {prob.promp.joint_names[i]} {label}", w))
    return out


def candidates(prob: DeformationProblem, ev: Evaluation, previous=None, demos=True,
               n_joints: int = 3) -> list[tuple[str, np.ndarray]]:
    """Every candidate start, matched to the executed plan (module docstring)."""
    names, plans = ["returned"], [prob.mu]
    if previous is not None:
        names.append("previous")
        plans.append(np.asarray(previous, dtype=float))
    if demos:
        names += [f"demo {k}" for k in range(len(prob.promp.demo_weights))]
        plans += list(prob.promp.demo_weights)
    for name, w in detours(prob, ev, n_joints):
        names.append(name)
        plans.append(w)
    plans_array = np.array(plans)
    # a plan that is the executed one before matching (the previous replan's plan, most
    # often) differs from it after only by the goal's projection, and runs to where the
    # executed plan's run goes: one start, not two
    live = prob.active
    other = np.abs(plans_array[:, live] - ev.weights[live]).max(axis=1) > SAME_START
    kept = [name for name, keep in zip(names, other, strict=True) if keep]
    return [("given", ev.weights)] + list(zip(kept, prob.matched(plans_array[other]), strict=True))


def ranked(prob: DeformationProblem, ev: Evaluation, options: list[tuple[str, np.ndarray]]) -> list[Start]:
    """``options`` ranked by their estimated violation, then objective (module docstring)."""
    pc = ev.clearance.path
    blocked = pc.slack < 0.0
    blocked[0] = False
    windows = np.flatnonzero(blocked.any(axis=1))
    weights = np.array([w for _, w in options])
    limit = prob.limits.violations(weights)
    if prob.goal is not None:  # a start that does not arrive at rest is far from an answer
        limit = limit + prob.goal.violations(weights)
    if len(windows):
        path = prob.path
        n_opt, n_win = len(options), len(windows)
        q = np.einsum("jn,cdn->cjd", path.phi[windows], prob.promp.weight_matrix(weights)).reshape(-1, prob.nq)
        d = prob.robot.capsule_clearance.masked_separation(q, np.tile(np.arange(n_win), n_opt),
                                                           path.groups.centre[windows], path.groups.radius[windows],
                                                           blocked[windows])
        clear = np.maximum(prob.margin - d.reshape(n_opt, n_win).min(axis=1), 0.0)
    else:
        clear = np.zeros(len(options))
    score = clear + limit
    e = weights - prob.mu
    objective = ((e @ prob.d_matrix) * e).sum(axis=1)
    order = np.lexsort((objective, np.round(score, 3)))
    live = weights[:, prob.active]
    same = np.abs(live[:, None, :] - live[None, :, :]).max(axis=2) <= SAME_START  # (C, C)
    np.fill_diagonal(same, False)
    kept = order.tolist()
    if same.any():  # a start that is the same plan as a better-ranked one adds nothing
        kept = []
        for k in order.tolist():
            if not same[k, kept].any():
                kept.append(k)
    return [Start(options[k][0], weights[k], float(score[k]), float(objective[k])) for k in kept]
