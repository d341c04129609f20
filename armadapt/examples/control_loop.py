"""A robot control script: a fixed-rate loop that calls ``Adapter.step`` every cycle.

On a real cell, ``read_hand()`` returns the newest wrist marker sample from the motion
capture when one has come since the last cycle (None otherwise, NaN when the marker is
lost) and ``send_to_robot(cmd)`` streams the joint position, velocity and
acceleration to the robot's controller. Here the hand comes from the simulated person
of the pick-and-place scene at ``--marker-rate`` and the commands are only checked, so
the script runs anywhere:

    python -m armadapt.examples.control_loop --rate 1000 --seconds 10   # 1 kHz, markers at 100 Hz
    python -m armadapt.examples.control_loop --rate 100 --fast          # as fast as it goes
    python -m armadapt.examples.control_loop --seconds 60 --view        # and watch it in meshcat

It prints its cycle statistics at the end: how long ``step`` took (median, p99, p99.9,
max), how many cycles overran the period, and how close the command stream came to
the arm's velocity, acceleration and jerk limits (finite differences, as the robot's
controller checks them). The replanner runs in a worker process started with "spawn":
a script that makes a threaded adapter must do so under ``if __name__ ==
"__main__":``. With ``--view`` a display thread draws the latest command, hand and
forecast at about 30 Hz.
"""

from __future__ import annotations

import argparse
import gc
import threading
import time

import numpy as np

import armadapt as aa
from armadapt.output import limit_ratios
from armadapt.scene import Scene
from armadapt.sim.human import SimulatedHuman
from armadapt.sim.runner import human_params, learn_human


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m armadapt.examples.control_loop",
                                     description=__doc__.splitlines()[0].replace("``", ""))
    parser.add_argument("--rate", type=float, default=1000.0, help="control rate (Hz, default 1000)")
    parser.add_argument("--marker-rate", type=float, default=100.0, help="motion capture rate (Hz, default 100)")
    parser.add_argument("--seconds", type=float, default=10.0, help="how long to run (s, default 10)")
    parser.add_argument("--mode", default="hybrid", choices=("none", "spatial", "temporal", "hybrid"),
                        help="adaptation mode (default hybrid)")
    parser.add_argument("--fast", action="store_true", help="do not wait for the wall clock")
    parser.add_argument("--view", action="store_true", help="draw the cell live in meshcat")
    args = parser.parse_args(argv)

    scene = Scene.load("pick_place")
    robot = aa.Robot.load(scene.robot)
    # the person's goals, dwell times and habits, learned in a robot-free phase; on a
    # real cell: aa.HumanPredictor.load("learned_human.json") saved by predictor.save(...)
    predictor = aa.HumanPredictor.from_dict(learn_human(scene, seed=0).to_dict())
    person = SimulatedHuman(scene.goals(), scene.human.task, human_params(scene), rng=1)
    period = 1.0 / args.rate
    every = max(int(round(args.rate / args.marker_rate)), 1)
    n = int(args.seconds * args.rate)

    def read_hand(k: int, t: float):
        return person.observe(t) if k % every == 0 else None  # None: no new sample this cycle

    sent = np.empty((n, robot.nq))
    steps = np.empty(n)
    with aa.Adapter(robot, scene.load_motions(), predictor, args.mode, dwell=scene.dwell,
                    threaded=True) as adapter:
        display = Display(robot, predictor, adapter) if args.view else None
        last_status = None
        gc.collect()
        gc.freeze()  # what was made during set-up stays out of the collector's way
        gc.disable()  # and no collection pauses a cycle (re-enabled below)
        start = time.perf_counter()
        try:
            for k in range(n):
                t = (k + 1) * period
                if not args.fast:
                    while time.perf_counter() < start + k * period:  # busy-wait: the cycle starts on time
                        pass
                hand = read_hand(k, t)
                tick = time.perf_counter()
                cmd = adapter.step(t, hand)
                steps[k] = time.perf_counter() - tick
                sent[k] = cmd.q  # send_to_robot(cmd): e.g. robot.set_joint_command(cmd.q, cmd.qd, cmd.qdd)
                if display is not None:
                    display.latest = (cmd.q, hand, t)
                if cmd.status.word != last_status:
                    print(f"{t:7.3f} s  motion {cmd.motion}  phase {cmd.phase:.3f}  {cmd.status}")
                    last_status = cmd.status.word
        finally:
            gc.enable()
            gc.unfreeze()
            if display is not None:
                display.stop()
    report(robot, adapter, steps, sent, period)
    return 0


def report(robot, adapter, steps, sent, period) -> None:
    us = 1e6 * steps
    print(f"{len(steps)} cycles at {1 / period:.0f} Hz: step median {np.median(us):.0f} us, "
          f"p99 {np.percentile(us, 99):.0f} us, p99.9 {np.percentile(us, 99.9):.0f} us, max {us.max():.0f} us; "
          f"{int(np.sum(steps > period))} overran the {1e3 * period:.1f} ms period")
    ratios = limit_ratios(robot, sent, period)
    print("largest ratio to the limits: " + ", ".join(f"{k} {v:.2f}" for k, v in ratios.items()))
    replans = np.array(adapter.replan_times)
    if len(replans):
        print(f"{len(replans)} replans taken over, worker time median {1e3 * np.median(replans):.1f} ms, "
              f"p99 {1e3 * np.percentile(replans, 99):.1f} ms")


class Display:
    """Draws the latest (q, hand, t) and forecast in a live viewer from its own thread."""

    def __init__(self, robot, predictor, adapter, fps: float = 30.0):
        from armadapt.viz import Viewer

        self.viewer = Viewer(robot, goals=predictor.goals)
        self.adapter, self.fps = adapter, fps
        self.latest = None
        self.running = True
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        while self.running:
            if self.latest is not None:
                q, hand, t = self.latest
                self.viewer.show(q, hand=hand, prediction=self.adapter.last_prediction, t=t)
            time.sleep(1.0 / self.fps)

    def stop(self) -> None:
        self.running = False
        self.thread.join()
        self.viewer.close()


if __name__ == "__main__":
    raise SystemExit(main())
