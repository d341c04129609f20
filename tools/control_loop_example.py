#!/usr/bin/env python
"""A robot control script: a fixed-rate loop that calls ``Adapter.step`` every cycle.

On a real cell, ``read_hand()`` returns the latest wrist marker from the motion
capture (NaN when it is lost) and ``send_to_robot(cmd)`` streams the joint position,
velocity and acceleration to the robot's position or impedance controller. Here the
hand comes from the simulated person of the pick-and-place scene and the commands
are only logged, so the script runs anywhere:

    python tools/control_loop_example.py --seconds 10           # in real time
    python tools/control_loop_example.py --seconds 10 --fast    # as fast as it goes
    python tools/control_loop_example.py --seconds 60 --view    # and watch it in meshcat

With ``--view`` a display thread draws the latest command, hand and forecast in a
live meshcat viewer at about 30 Hz, so that drawing never delays a control cycle.
"""

from __future__ import annotations

import argparse
import threading
import time

import numpy as np

import armadapt as aa
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params, learn_human

RATE = 100.0  # Hz


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--mode", default="hybrid", choices=("none", "spatial", "temporal", "hybrid"))
    parser.add_argument("--fast", action="store_true", help="do not wait for the wall clock")
    parser.add_argument("--view", action="store_true", help="draw the cell live in meshcat")
    args = parser.parse_args()

    scene = Scene.load("pick_place")
    robot = aa.Robot.load(scene.robot)
    # the person's goals, dwell times and habits, learned in a robot-free phase; on a
    # real cell: aa.HumanPredictor.load("learned_human.json") saved by predictor.save(...)
    predictor = aa.HumanPredictor.from_dict(learn_human(scene, seed=0).to_dict())
    adapter = aa.Adapter(robot, scene.load_motions(), predictor, args.mode, dwell=scene.dwell, threaded=True)
    person = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=1)

    def read_hand(t: float) -> np.ndarray:
        return person.observe(t)

    def send_to_robot(cmd: aa.Command) -> None:
        pass  # e.g. robot.set_joint_command(cmd.q, cmd.qd, cmd.qdd)

    latest: dict = {}
    display = Display(robot, predictor, latest) if args.view else None
    period = 1.0 / RATE
    start = time.monotonic()
    last_status = None
    try:
        for k in range(1, int(args.seconds * RATE) + 1):
            t = k * period
            hand = read_hand(t)
            cmd = adapter.step(t, hand)
            send_to_robot(cmd)
            latest.update(q=cmd.q, hand=hand, prediction=adapter.last_prediction, t=t)
            if cmd.status != last_status:
                print(f"{t:6.2f} s  motion {cmd.motion}  phase {cmd.phase:.3f}  {cmd.status}")
                last_status = cmd.status
            if not args.fast:
                time.sleep(max(0.0, start + t - time.monotonic()))
    finally:
        adapter.close()
        if display is not None:
            display.stop()
    late = np.array(adapter.replan_times)
    print(f"{len(late)} replans, median {1e3 * np.median(late):.1f} ms, p99 {1e3 * np.percentile(late, 99):.1f} ms")
    return 0


class Display:
    """Draws ``latest`` (q, hand, prediction, t) in a live viewer from its own thread."""

    def __init__(self, robot, predictor, latest: dict, fps: float = 30.0):
        from armadapt.viz import Viewer

        self.viewer = Viewer(robot, goals=predictor.goals)
        self.latest, self.fps = latest, fps
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while self.running:
            state = dict(self.latest)
            if state:
                self.viewer.show(state["q"], hand=state["hand"], prediction=state["prediction"], t=state["t"])
            time.sleep(1.0 / self.fps)

    def stop(self) -> None:
        self.running = False
        self.thread.join()
        self.viewer.close()


if __name__ == "__main__":
    raise SystemExit(main())
