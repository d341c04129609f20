"""The ``armadapt`` command: teach, simulate, study, play, demo, scenes, bench.

Errors a user can cause are printed as one line on stderr and exit with status 2;
nothing half-written is left behind.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from . import __version__
from ._io import refuse_overwriting
from .errors import ArmadaptError


def _integer(least: int):
    """argparse type: a whole number >= ``least``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
        if value < least:
            raise argparse.ArgumentTypeError(f"must be at least {least}, got {value}")
        return value

    return parse


def _number(*, positive: bool):
    """argparse type: a finite number > 0 (``positive``) or >= 0."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        if not (value > 0 if positive else value >= 0) or value == float("inf"):
            raise argparse.ArgumentTypeError(f"must be a finite number {'>' if positive else '>='} 0, got {text!r}")
        return value

    return parse


_at_least_two, _count = _integer(2), _integer(1)
_positive, _non_negative = _number(positive=True), _number(positive=False)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="armadapt", description=__doc__.splitlines()[0].replace("``", ""))
    parser.add_argument("--version", action="version", version=f"armadapt {__version__}")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="log what the library does: -v what happens, -vv every replan")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("teach", help="turn recorded joint trajectories into a ProMP file")
    p.add_argument("demos", nargs="+", metavar="DEMO", help="CSV, NPZ or ROS bag files")
    p.add_argument("--robot", required=True, help="shipped robot name (panda, ur5, xarm7), a robot TOML file or a URDF")
    p.add_argument("-o", "--output", required=True, metavar="OUT.promp.json")
    p.add_argument("--n-basis", type=_at_least_two, default=7, help="basis functions per joint (default 7)")
    p.add_argument("--ridge", type=_non_negative, default=1e-6, help="ridge regularisation (default 1e-6)")
    p.add_argument("--plot", metavar="OUT.png", help="write a per-joint plot of the fit")
    p.add_argument("--topic", help="JointState topic of ROS bags with several")
    p.set_defaults(func=_cmd_teach)

    p = sub.add_parser("simulate", help="simulate a scene in one mode and write a run file")
    p.add_argument("scene", metavar="SCENE.toml", help="scene file (or a shipped scene name: pick_place)")
    p.add_argument("--mode", default="spatial", choices=("none", "spatial", "temporal", "hybrid"))
    p.add_argument("--seed", type=_integer(0), default=0,
                   help="the run's seed: the person and the forecast (default 0)")
    p.add_argument("--cycles", type=_count, default=None, help="shared task cycles (default: the scene's)")
    p.add_argument("-o", "--output", required=True, metavar="RUN.npz")
    p.set_defaults(func=_cmd_simulate)

    p = sub.add_parser("play", help="replay a run file in meshcat, or write it as one offline HTML file")
    p.add_argument("run", metavar="RUN.npz", help="run file (from simulate or demo)")
    p.add_argument("--speed", type=_positive, default=1.0, help="times real time (default 1)")
    p.add_argument("--collision", action="store_true", help="draw the capsule model instead of the meshes")
    p.add_argument("--html", metavar="OUT.html", help="write a self-contained HTML replay instead of playing live")
    p.add_argument("--stride", type=_count, default=1, help="HTML: keep every n-th recorded step")
    p.add_argument("--screenshot", metavar="OUT.png", help="HTML: also a PNG of it from headless Chromium")
    p.add_argument("--at", type=_non_negative, default=None, metavar="SECONDS",
                   help="screenshot: the moment of the run to show (default: 1 s after loading)")
    p.add_argument("--open", action="store_true", help="live: open the viewer in a web browser")
    p.add_argument("--no-wait", action="store_true",
                   help="live: play without waiting for a browser, and exit at the end")
    p.set_defaults(func=_cmd_play)

    p = sub.add_parser("export", help="write a run file as a ROS 2 bag (MCAP) for Foxglove, RViz and ros2 bag play",
                       description="Topics: /joint_states (the commands), /armadapt/plan (each replan's plan), "
                                   "/armadapt/hand and /armadapt/hand_true (markers), /armadapt/forecast (the "
                                   "predicted particles), stamped with the run's clock. Example: armadapt export "
                                   "run.npz -o run.mcap")
    p.add_argument("run", metavar="RUN.npz", help="run file (from simulate or demo)")
    p.add_argument("-o", "--output", required=True, metavar="RUN.mcap",
                   help="an .mcap file, or a new rosbag2 folder for any other name")
    p.add_argument("--joint-names", default=None, metavar="NAME,NAME,...",
                   help="the controller's joint names in the robot's order (default: the robot's)")
    p.add_argument("--frame", default="world", help="frame_id of the positions (default world)")
    p.set_defaults(func=_cmd_export)

    p = sub.add_parser("demo", help="the main job: every mode on the default scene, metrics, plots, replays")
    p.add_argument("-o", "--output", default="armadapt-demo", help="report folder (default armadapt-demo)")
    p.add_argument("--seeds", type=_count, default=None,  # None: armadapt.sim.demo.DEMO_SEEDS (not imported for --help)
                   help="seeds per mode (default 3)")
    p.add_argument("--scene", default="pick_place", help="scene file or shipped scene name (default pick_place)")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("scenes", help="list the shipped scenes, or copy one (with its demos and ProMPs) to a folder",
                       description="Without a name: list the shipped scenes. With one: copy it, with its demos "
                                   "and ProMP files, so that its paths work after pip install. Example: armadapt "
                                   "scenes pick_place -o my-cell")
    p.add_argument("name", nargs="?", help="the scene to copy (default: list them)")
    p.add_argument("-o", "--output", default=".", help="folder to copy into (default: the current folder)")
    p.set_defaults(func=_cmd_scenes)

    p = sub.add_parser("study", help="a grid of simulated runs (seeds x modes x parameters), its table and statistics",
                       description="Run every combination of --param values in every mode for every seed, on all "
                                   "local cores or an existing Dask cluster; finished runs in DIR/results.csv are "
                                   "not run again. Example: armadapt study pick_place --seeds 10 "
                                   "--param adapter.margin=0.08,0.12 -o margin-study")
    p.add_argument("scene", help="scene file or shipped scene name")
    p.add_argument("--seeds", type=_count, default=10, help="seeds per mode and parameter combination (default 10)")
    p.add_argument("--modes", default=",".join(("none", "spatial", "temporal", "hybrid")),
                   help="comma-separated modes (default none,spatial,temporal,hybrid)")
    p.add_argument("--param", action="append", default=[], metavar="SECTION.FIELD=V1,V2",
                   help="a scene key and the values to try (repeatable), e.g. human.reach_base=0.45,0.65")
    p.add_argument("--workers", type=_count, default=None, help="local processes (default: every core)")
    p.add_argument("--cluster", default=None, metavar="tcp://HOST:PORT",
                   help="run on this Dask scheduler instead (its workers need armadapt installed)")
    p.add_argument("-o", "--output", default="armadapt-study", help="output folder (default armadapt-study)")
    p.set_defaults(func=_cmd_study)

    p = sub.add_parser("bench", help="the benchmarks behind BENCHMARKS.md")
    from .bench import SECTIONS

    p.add_argument("sections", nargs="*", metavar="SECTION",
                   help=f"sections to run: {', '.join(SECTIONS)} (default: all). Example: armadapt bench human spatial")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke test, not a measurement)")
    p.set_defaults(func=_cmd_bench)
    return parser


def _cmd_teach(args) -> int:
    from .robot import Robot
    from .teach import format_report, teach

    refuse_overwriting({"demo": list(args.demos)}, {"ProMP file": args.output, "--plot": args.plot})
    robot = Robot.load(args.robot)
    result = teach(args.demos, robot, args.output, n_basis=args.n_basis, ridge=args.ridge, plot=args.plot,
                   topic=args.topic)
    print(format_report(result, args.output))
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0


def _cmd_scenes(args) -> int:
    from .scene import copy_scene, shipped_scenes

    if args.name is None:
        for name, description, path in shipped_scenes():
            print(f"{name:14s} {description}  ({path})")
        return 0
    target = copy_scene(args.name, args.output)
    print(f"scene copied to {target}: armadapt simulate {target} --mode hybrid -o run.npz")
    return 0


def _cmd_study(args) -> int:
    from .sim.study import parse_param, run_study

    params: dict = {}
    for text in args.param:
        key, values = parse_param(text)
        if key in params:
            raise ArmadaptError(f"--param {key} given twice")
        params[key] = values
    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    run_study(args.scene, args.output, args.seeds, modes, params, args.workers, args.cluster)
    return 0


def _cmd_simulate(args) -> int:
    from ._io import check_writable_target
    from .sim.runner import simulate

    refuse_overwriting({"scene": args.scene if Path(args.scene).exists() else None}, {"run file": args.output})
    check_writable_target(args.output, "run file")
    run = simulate(args.scene, args.mode, args.seed, shared_cycles=args.cycles)
    run.save(args.output)
    m = run.metrics
    print(f"{args.mode} (seed {args.seed}): {m['duration']:.1f} s, {m['robot_motions']} robot motions, "
          f"{m['assemblies']} assemblies, min separation {m['min_separation']:.3f} m, "
          f"{m['time_in_margin']:.2f} s inside the margin, {m['contacts']} contacts, "
          f"replan p99 {1e3 * m['replan_p99']:.1f} ms")
    print(f"run written to {args.output}")
    return 0


def _cmd_play(args) -> int:
    from ._io import check_writable_target
    from .viz.replay import play, write_html

    if args.html is None:
        if args.screenshot or args.at is not None:
            raise ArmadaptError("--screenshot and --at need --html OUT.html")
        play(args.run, speed=args.speed, collision=args.collision, open_browser=args.open,
             wait_for_browser=not args.no_wait, linger=not args.no_wait)
        return 0
    refuse_overwriting({"run file": args.run}, {"--html": args.html, "--screenshot": args.screenshot})
    check_writable_target(args.html, "HTML replay")
    if args.screenshot:
        check_writable_target(args.screenshot, "screenshot")
    out = write_html(args.run, args.html, collision=args.collision, stride=args.stride)
    print(f"HTML replay written to {out} ({out.stat().st_size / 1e6:.1f} MB)")
    if args.screenshot:
        from .viz.browser import screenshot

        screenshot(out, args.screenshot, moment=args.at)
        print(f"screenshot written to {args.screenshot}")
    return 0


def _cmd_export(args) -> int:
    from .ros import export_run

    refuse_overwriting({"run file": args.run}, {"-o": args.output})
    names = None if args.joint_names is None else [n.strip() for n in args.joint_names.split(",")]
    out = export_run(args.run, args.output, joint_names=names, frame_id=args.frame)
    size = out.stat().st_size if out.is_file() else sum(f.stat().st_size for f in out.iterdir())
    print(f"ROS 2 bag written to {out} ({size / 1e6:.1f} MB)")
    return 0


def _cmd_demo(args) -> int:
    from .sim.demo import run_demo

    return run_demo(args.output, seeds=args.seeds, scene=args.scene)


def _cmd_bench(args) -> int:
    from .bench import run_bench

    return run_bench(args.sections, quick=args.quick)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    level = {0: logging.WARNING, 1: logging.INFO}.get(args.verbose, logging.DEBUG)
    logging.basicConfig(level=level, format="%(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except ArmadaptError as exc:
        print(f"armadapt {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
