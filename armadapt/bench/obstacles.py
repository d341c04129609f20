"""Generated obstacle cases: a sphere in the way of one link, with a detour known to exist.

For any arm, :func:`taught_motion` makes a ProMP from synthetic demonstrations (minimum
jerk between two collision-free poses, with a little variation, as a person teaching
by hand would give). :func:`obstacle_case` then blocks it: it builds a detour first (a
smooth bump of one to three of the joints that carry a chosen link, in the middle of
the motion, zero at both ends, so the start and the end stay where they were), and
places a sphere on the link's path where the original motion passes through it. The
case is kept only if the detour is verified on the mesh model *and* on the capsule
model the deformer keeps (every link at least ``margin`` from the sphere at 400 phases,
plus a cushion), stays inside the joint position and velocity limits, and the taught
motion itself comes well inside the margin on the mesh model. A deformer that misses
such a case misses a solution that demonstrably exists.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..demos import Demo
from ..prediction import Prediction
from ..promp import ProMP

MARGIN = 0.10  # m, the deformer's default
DENSE = 400  # phases of the verification


@dataclass(frozen=True, eq=False)
class ObstacleCase:
    """A blocked motion: the sphere ``prediction`` (static), the body it blocks, the phase
    the replan starts at, and the detour that keeps every link clear."""

    arm: str
    robot: object
    promp: ProMP
    body: str
    phase: float
    prediction: Prediction
    detour: np.ndarray
    taught_clearance: float  # m, mesh model, the taught motion (below the margin)
    detour_clearance: float  # m, mesh model


def minimum_jerk(tau: np.ndarray) -> np.ndarray:
    """``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5``: rest to rest on [0, 1]."""
    return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau * tau)


def _pose_pair(robot, rng, max_move: float) -> tuple[np.ndarray, np.ndarray] | None:
    """Two poses well inside the limits whose straight joint path is self-collision free."""
    lo = np.maximum(robot.lower, -2.8)
    hi = np.minimum(robot.upper, 2.8)
    inner_lo, inner_hi = lo + 0.2 * (hi - lo), hi - 0.2 * (hi - lo)
    q0 = rng.uniform(inner_lo, inner_hi)
    q1 = np.clip(q0 + rng.uniform(-max_move, max_move, robot.nq), inner_lo, inner_hi)
    path = q0 + np.linspace(0.0, 1.0, 12)[:, None] * (q1 - q0)
    if any(robot.self_clearance(q)[0] < 0.0 for q in path):
        return None
    tool = robot.tool_position(path[[0, -1]])
    if np.linalg.norm(tool[1] - tool[0]) < 0.25:
        return None
    return q0, q1


def taught_motion(robot, rng, n_demos: int = 8, duration: float = 3.0, max_move: float = 1.2,
                  attempts: int = 200) -> ProMP:
    """A ProMP of ``n_demos`` minimum-jerk demonstrations between two random poses."""
    rng = np.random.default_rng(rng)
    for _ in range(attempts):
        pair = _pose_pair(robot, rng, max_move)
        if pair is not None:
            break
    else:
        raise RuntimeError(f"no collision-free motion found for {robot.name}")
    q0, q1 = pair
    demos = []
    for _ in range(n_demos):
        length = duration * (1.0 + 0.05 * rng.standard_normal())
        t = np.linspace(0.0, length, int(length * 100) + 1)
        tau = t / length
        start = q0 + 0.01 * rng.standard_normal(robot.nq)
        end = q1 + 0.01 * rng.standard_normal(robot.nq)
        bump = 0.03 * rng.standard_normal(robot.nq)
        q = start + minimum_jerk(tau)[:, None] * (end - start) + np.sin(np.pi * tau)[:, None] ** 2 * bump
        demos.append(Demo(t, np.clip(q, robot.lower, robot.upper), robot.joint_names, source="synthetic"))
    return ProMP.fit(demos)


def _supporting_joints(robot, body: int) -> list[int]:
    """Columns of q whose joints carry ``body`` (its joint and its ancestors)."""
    chain = robot.chain
    joint = int(robot.capsule_clearance.body_joint[body])
    cols = []
    while joint > 0:
        cols.append(int(chain.q_index[joint]))
        joint = int(chain.parent[joint])
    return cols


def _body_points(robot, body: int, q: np.ndarray) -> np.ndarray:
    """World points along the axes of the body's capsules at ``q``: ends and middles, (P, 3)."""
    caps = robot.capsule_clearance
    a, b = caps.world_segments(q)
    lo, hi = int(caps.body_start[body]), int(caps.body_start[body + 1])
    t = np.array([0.0, 0.25, 0.5, 0.75, 1.0])[:, None, None]
    return (a[lo:hi][None] + t * (b[lo:hi] - a[lo:hi])[None]).reshape(-1, 3)


def _levers(robot, body: int, q: np.ndarray, cols: list[int]) -> np.ndarray:
    """How far (m per rad) each joint ``cols`` moves the middle of the body's first capsule at ``q``."""
    base = _body_points(robot, body, q)[2]
    out = []
    for col in cols:
        dq = np.zeros(robot.nq)
        dq[col] = 1e-4
        out.append(np.linalg.norm(_body_points(robot, body, q + dq)[2] - base) / 1e-4)
    return np.maximum(np.array(out), 1e-6)


def _dense_min(robot, promp, w, centre, radius, phase) -> float:
    z = np.linspace(phase, 1.0, DENSE)
    return robot.clearance_batch(promp.trajectory(w, z), centre[None], radius, activation=0.5).min


def _within_limits(robot, promp, w, phase) -> bool:
    """Positions, and velocities and accelerations at the taught rate, inside 90 % of the
    limits at 1000 phases (the deformer keeps all three)."""
    z = np.linspace(phase, 1.0, 1000)
    q = promp.trajectory(w, z)
    qd = promp.trajectory(w, z, 1) / promp.duration
    qdd = promp.trajectory(w, z, 2) / promp.duration**2
    return bool(np.all(q >= robot.lower + 2e-3) and np.all(q <= robot.upper - 2e-3)
                and np.all(np.abs(qd) <= 0.9 * robot.velocity_limit)
                and np.all(np.abs(qdd) <= 0.9 * robot.acceleration_limit))


def _matched(promp, w, phase) -> np.ndarray:
    """``w`` moved (smallest change in the ProMP's own metric) to match the taught
    motion's position, phase velocity and phase acceleration at ``phase`` and its
    position and phase velocity at the end, so that a replan that starts there can take
    it without a jump (the deformer's continuity), and it ends where the motion ends."""
    nq, n = promp.n_joints, promp.n_basis
    rows = []
    for z, derivatives in ((phase, (0, 1, 2)), (1.0, (0, 1))):
        for basis_row in (promp.basis(z, k) for k in derivatives):
            for i in range(nq):
                row = np.zeros(nq * n)
                row[i * n:(i + 1) * n] = basis_row
                rows.append(row)
    rows = np.array(rows)
    s = np.diag(promp.sigma_w)
    gram = (rows * s) @ rows.T
    lam = np.linalg.solve(gram + 1e-12 * np.trace(gram) * np.eye(len(gram)), rows @ (promp.mu_w - w))
    return w + s * (rows.T @ lam)


def obstacle_case(arm: str, robot, mesh_robot, promp: ProMP, body: int, rng, attempts: int = 40,
                  margin: float = MARGIN, cushion: float = 0.01, mid_motion: bool = False,
                  tool_away: float | None = None, tally: dict | None = None) -> ObstacleCase | None:
    """A sphere that blocks ``body`` on the taught motion, with a verified detour (module
    docstring); None if no such case was found in ``attempts`` tries. ``tool_away`` (m):
    the tool frame also stays at least this far from the sphere on the taught motion
    (an obstacle that only a middle link meets). ``tally`` counts why candidates were
    turned down."""
    rng = np.random.default_rng(rng)
    tally = {} if tally is None else tally

    def reject(why: str) -> None:
        tally[why] = tally.get(why, 0) + 1

    cols = _supporting_joints(robot, body)
    n = promp.n_basis
    centres = promp.basis.centers
    # the sphere goes where the link moves fast: a link that lingers near it cannot be
    # taken around by a bump in the middle of the motion
    z_grid = np.linspace(0.3, 0.7, 41)
    points = np.array([_body_points(robot, body, q) for q in promp.trajectory(promp.mu_w, z_grid)])
    speed = np.linalg.norm(np.gradient(points, z_grid, axis=0), axis=2).max(axis=1)
    weight = speed**2 / np.sum(speed**2)
    for _ in range(attempts):
        z_c = float(rng.choice(z_grid, p=weight)) + rng.uniform(-0.005, 0.005)
        phase = rng.uniform(0.0, z_c - 0.25) if mid_motion else 0.0
        q_taught = promp.trajectory(promp.mu_w, [z_c])[0]
        # one to three of the joints that carry the link, chosen by how far they move it
        # (m per rad at the link's middle), each by what moves it 20-40 cm
        lever = _levers(robot, body, q_taught, cols)
        moved = rng.choice(cols, size=min(len(cols), int(rng.integers(1, 4))), replace=False,
                           p=lever / lever.sum())
        bump = np.exp(-(((centres - z_c) / rng.uniform(0.15, 0.3)) ** 2))
        bump[0] = bump[-1] = 0.0
        detour = promp.mu_w.copy()
        for col in moved:
            amount = min(rng.uniform(0.2, 0.4) / max(lever[cols.index(col)], 1e-3), 1.5) / len(moved) ** 0.5
            detour[col * n:(col + 1) * n] += rng.choice([-1.0, 1.0]) * amount * bump
        detour = _matched(promp, detour, phase)
        q_detour = promp.trajectory(detour, [z_c])[0]
        # the point of the link that the detour moves most (of those the tool stays away
        # from), a little off the link's axis
        points = _body_points(robot, body, q_taught)
        moved_by = np.linalg.norm(_body_points(robot, body, q_detour) - points, axis=1)
        if tool_away is not None:
            tool = robot.tool_position(promp.trajectory(promp.mu_w, np.linspace(phase, 1.0, 60)))
            far = np.linalg.norm(tool[None] - points[:, None], axis=2).min(axis=1) >= tool_away + 0.02
            if not far.any():
                reject("the tool comes near every point of the link")
                continue
            moved_by = np.where(far, moved_by, 0.0)
        pick = int(np.argmax(moved_by))
        if moved_by[pick] < 0.2:
            reject("the detour moves the link less than 20 cm")
            continue
        centre = points[pick] + rng.normal(0.0, 0.01, 3)
        if np.max(np.abs(promp.trajectory(detour - promp.mu_w, [1.0])[0])) > 2e-3:
            reject("the detour does not end where the motion ends")
            continue
        if not _within_limits(robot, promp, detour, phase):
            reject("the detour leaves the joint limits")
            continue
        radius = min(_dense_min(robot, promp, detour, centre, 0.0, phase), 0.12 + margin + cushion) - margin - cushion
        if radius < 0.03:
            reject("no room for a sphere of 3 cm")
            continue
        detour_mesh = _dense_min(mesh_robot, promp, detour, centre, radius, phase)
        taught_mesh = _dense_min(mesh_robot, promp, promp.mu_w, centre, radius, phase)
        if detour_mesh < margin + cushion:
            reject("the detour is not clear on the mesh model")
            continue
        if taught_mesh > margin - 0.03:
            reject("the taught motion is not blocked on the mesh model")
            continue
        t0 = phase * promp.duration
        pred = Prediction.static(centre, radius, t0=t0, horizon=promp.duration * (1.0 - phase) + 1.0, dt=0.05)
        return ObstacleCase(arm, robot, promp, robot.body_names[body], phase, pred, detour, taught_mesh, detour_mesh)
    return None


def blocked_bodies(robot) -> list[int]:
    """Bodies a sphere can block: carried by at least two joints (a detour needs a joint
    upstream to move them)."""
    return [b for b in range(len(robot.body_names)) if len(_supporting_joints(robot, b)) >= 2]


def case_suite(arms: dict, n_cases: int, seed: int = 0, mid_motion_share: float = 0.3,
               tally: dict | None = None) -> list[ObstacleCase]:
    """About ``n_cases`` cases, shared evenly by ``arms`` ({name: (robot, mesh robot)}),
    each arm's cycling through its links that can be blocked, one generated motion per
    candidate; a share of them starts mid-motion. ``tally`` counts the rejections."""
    rng = np.random.default_rng(seed)
    names = list(arms)
    share = [n_cases // len(names) + (k < n_cases % len(names)) for k in range(len(names))]
    cases: list[ObstacleCase] = []
    for arm, wanted in zip(names, share, strict=True):
        robot, mesh = arms[arm]
        bodies = blocked_bodies(robot)
        got = tries = 0
        while got < wanted and tries < 30 * wanted:
            body = bodies[tries % len(bodies)]
            tries += 1
            promp = taught_motion(robot, rng)
            case = obstacle_case(arm, robot, mesh, promp, body, rng, mid_motion=rng.random() < mid_motion_share,
                                 tally=tally)
            if case is not None:
                cases.append(case)
                got += 1
    return cases
