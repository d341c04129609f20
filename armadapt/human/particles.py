"""Particle propagation of the hand forecast (a compiled kernel).

Each particle is a hand that either moves toward a target point or dwells at a goal.
A moving particle follows a critically damped attractor toward its target ``g`` (a
point drawn from the goal's learned Gaussian), starting from the filtered velocity::

    a = w^2 (g - p) - 2 w v + noise,     w = omega (1/s)

which gives the bell-shaped speed profile of a reach. When it is within
``arrive_radius`` of the target and slow, it dwells for a time drawn from the goal's
learned dwell distribution (log-normal around the mean), then draws its next goal from
the transition model and moves on. Integration: semi-implicit Euler with ``substeps``
per forecast step. All random numbers are drawn beforehand from a numpy Generator, so
the forecast is reproducible from a seed.
"""

from __future__ import annotations

import numba
import numpy as np


@numba.njit(cache=True, nogil=True)
def propagate(p0, v0, goals, goal_chol, next_cdf, dwell_mean, dwell_sigma, omega, accel_std, dt, n_steps,
              substeps, arrive_radius, start_mode, start_goal, start_remaining, noise, leg_uniform, leg_normal,
              dwell_normal, out):  # pragma: no cover - compiled
    """Fill ``out`` (S, M, 3) with particle positions at each forecast step.

    start_mode[m]: 0 moving toward start_goal[m], 1 dwelling there for start_remaining[m] s.
    noise (M, S, 3) standard normals; leg_uniform (M, L); leg_normal (M, L, 3);
    dwell_normal (M, L): per leg draws for next goal, target offset and dwell time.
    """
    n_part = out.shape[1]
    n_legs = leg_uniform.shape[1]
    h = dt / substeps
    for m in range(n_part):
        px, py, pz = p0[0], p0[1], p0[2]
        vx, vy, vz = v0[0], v0[1], v0[2]
        goal = start_goal[m]
        mode = start_mode[m]
        remaining = start_remaining[m]
        leg = 0
        off = goal_chol[goal] @ leg_normal[m, 0]
        gx, gy, gz = goals[goal, 0] + off[0], goals[goal, 1] + off[1], goals[goal, 2] + off[2]
        if mode == 1:
            gx, gy, gz = px, py, pz
        for s in range(n_steps):
            ax_n, ay_n, az_n = noise[m, s, 0] * accel_std, noise[m, s, 1] * accel_std, noise[m, s, 2] * accel_std
            for _ in range(substeps):
                if mode == 1:
                    remaining -= h
                    vx = vy = vz = 0.0
                    if remaining <= 0.0:
                        leg = min(leg + 1, n_legs - 1)
                        u = leg_uniform[m, leg]
                        nxt = 0
                        while nxt < next_cdf.shape[1] - 1 and next_cdf[goal, nxt] < u:
                            nxt += 1
                        goal = nxt
                        off = goal_chol[goal] @ leg_normal[m, leg]
                        gx, gy, gz = goals[goal, 0] + off[0], goals[goal, 1] + off[1], goals[goal, 2] + off[2]
                        mode = 0
                    continue
                ax = omega * omega * (gx - px) - 2.0 * omega * vx + ax_n
                ay = omega * omega * (gy - py) - 2.0 * omega * vy + ay_n
                az = omega * omega * (gz - pz) - 2.0 * omega * vz + az_n
                vx += h * ax
                vy += h * ay
                vz += h * az
                px += h * vx
                py += h * vy
                pz += h * vz
                dist2 = (gx - px) ** 2 + (gy - py) ** 2 + (gz - pz) ** 2
                if dist2 < arrive_radius * arrive_radius:
                    mode = 1
                    remaining = dwell_mean[goal] * np.exp(dwell_sigma * dwell_normal[m, leg]
                                                          - 0.5 * dwell_sigma * dwell_sigma)
            out[s, m, 0] = px
            out[s, m, 1] = py
            out[s, m, 2] = pz
