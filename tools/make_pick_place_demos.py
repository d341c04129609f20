#!/usr/bin/env python
"""Generate the demonstrations of the pick-and-place scene and teach its two ProMPs.

The robot (Franka Panda from example-robot-data) refills box E from its store F
(``scenes/pick_place.toml`` places both). A person teaching it by demonstration would
not repeat a motion exactly, so every demonstration varies:

- timing: a minimum-jerk profile (Flash & Hogan) of 2.6-3.4 s along the path;
- the path: a cubic Bezier curve from the pose above the start station to the pose
  above the goal, lifting straight up and coming straight down, with its lift height
  and its end points varied by a few centimetres;
- a few demonstrations swerve high or wide (toward the robot, away from the person),
  as if avoiding someone reaching into the workspace.

Each Cartesian path sample (gripper pointing down, a slowly varying yaw) is turned
into joint positions by damped-least-squares inverse kinematics on the Pinocchio
model, warm-started from the previous sample with a small pull toward a reference
posture (so the elbow stays up and the joints move smoothly). Every sample is solved
to 0.1 mm and 1 mrad and inside the joint limits, or the script fails.

Recorded at 100 Hz; 12 demonstrations per motion; seeded, so the files are
reproducible:

    python tools/make_pick_place_demos.py            # writes scenes/pick_place/demos/*.csv
                                                     # and scenes/pick_place/*.promp.json
"""

from __future__ import annotations

import argparse
import os
import tomllib
from pathlib import Path

import numpy as np
import pinocchio as pin

import armadapt as aa
from armadapt.teach import format_report, teach

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "pick_place.toml"
RATE = 100.0  # Hz
APPROACH = 0.12  # m above a station where a motion starts and ends
N_DEMOS = 12


def minimum_jerk(n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def bezier_path(start, goal, lift, swerve, u) -> np.ndarray:
    """Cubic Bezier with control points ``lift`` above the ends, shifted by ``swerve``."""
    up = np.array([0.0, 0.0, 1.0])
    p1 = start + lift * up + swerve
    p2 = goal + lift * up + swerve
    u = u[:, None]
    return (1 - u) ** 3 * start + 3 * u * (1 - u) ** 2 * p1 + 3 * u**2 * (1 - u) * p2 + u**3 * goal


def down_rotation(yaw: float) -> np.ndarray:
    """Gripper z axis pointing down, rotated by ``yaw`` about the world z axis."""
    flip = np.diag([1.0, -1.0, -1.0])
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ flip


def solve_ik(robot, target: pin.SE3, q0, q_ref, iters: int = 200) -> np.ndarray:
    """Damped least squares on the 6-D log error of the tool frame, posture in the null space."""
    model, data = robot.model, robot.model.createData()
    fid = model.getFrameId(robot.tool_frame)
    q = q0.copy()
    for _ in range(iters):
        pin.framesForwardKinematics(model, data, q)
        err = pin.log6(data.oMf[fid].actInv(target)).vector
        if np.linalg.norm(err[:3]) < 1e-4 and np.linalg.norm(err[3:]) < 1e-3:
            return q
        jac = pin.computeFrameJacobian(model, data, q, fid, pin.ReferenceFrame.LOCAL)
        damp = 1e-4
        jjt = jac @ jac.T + damp * np.eye(6)
        dq = jac.T @ np.linalg.solve(jjt, err)
        null = np.eye(model.nv) - jac.T @ np.linalg.solve(jjt, jac)
        dq += null @ (0.05 * (q_ref - q))
        q = np.clip(q + dq, robot.lower + 1e-3, robot.upper - 1e-3)
    raise RuntimeError(f"IK did not converge for target {target.translation}")


def demo(robot, start, goal, rng, style: str, q_ref):
    duration = rng.uniform(2.6, 3.4)
    n = int(round(duration * RATE)) + 1
    t = np.arange(n) / RATE
    s = minimum_jerk(n)
    start = start + rng.normal(0, 0.015, 3) * [1, 1, 0.3]
    goal = goal + rng.normal(0, 0.015, 3) * [1, 1, 0.3]
    lift = rng.uniform(0.18, 0.30)
    swerve = np.zeros(3)
    if style == "high":
        lift = rng.uniform(0.40, 0.48)
    elif style == "wide":  # away from the person: toward the robot base (smaller x)
        swerve = np.array([-rng.uniform(0.15, 0.22), 0.0, 0.05])
    path = bezier_path(start, goal, lift, swerve, s)
    yaw0, yaw1 = rng.uniform(-0.15, 0.15, 2) + [np.arctan2(start[1], start[0]), np.arctan2(goal[1], goal[0])]
    q = np.empty((n, robot.nq))
    q_prev = q_ref.copy()
    for i in range(n):
        target = pin.SE3(down_rotation(yaw0 + (yaw1 - yaw0) * s[i]), path[i])
        q_prev = solve_ik(robot, target, q_prev, q_ref, iters=2000 if i == 0 else 200)
        q[i] = q_prev
    return t, q


def write_csv(path: Path, names, t, q) -> None:
    lines = ["time," + ",".join(names)]
    lines += [",".join(f"{v:.9f}" for v in (tt, *row)) for tt, row in zip(t, q, strict=True)]
    path.write_text("\n".join(lines) + "\n")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=2019)
    args = parser.parse_args()
    os.chdir(ROOT)  # the ProMP files record the demo paths relative to the checkout
    scene = tomllib.loads(SCENE.read_text())
    robot = aa.Robot.load(scene["robot"])
    stations = {k: np.array(v, dtype=float) for k, v in scene["stations"].items()}
    rng = np.random.default_rng(args.seed)
    out_dir = SCENE.parent / "pick_place" / "demos"
    out_dir.mkdir(parents=True, exist_ok=True)
    styles = ["normal"] * (N_DEMOS - 3) + ["high", "wide", "high"]
    lift = np.array([0.0, 0.0, APPROACH])
    # reference posture: elbow up, above the table between F and E
    q_ref = np.array([-0.3, 0.1, 0.0, -2.0, 0.0, 2.1, 0.5])
    for motion, (a, b) in {"F_to_E": ("F", "E"), "E_to_F": ("E", "F")}.items():
        files = []
        for i, style in enumerate(styles):
            t, q = demo(robot, stations[a] + lift, stations[b] + lift, rng, style, q_ref)
            path = (out_dir / f"{motion}_{i:02d}.csv").relative_to(ROOT)
            write_csv(path, robot.joint_names, t, q)
            files.append(path)
            print(f"{path}: {style}, {t[-1]:.2f} s, {len(t)} samples")
        output = (SCENE.parent / scene["robot_motions"][motion]).relative_to(ROOT)
        result = teach(files, robot, output)
        print(format_report(result, output))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
