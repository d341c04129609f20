"""The ``armadapt`` command: teach, simulate, play, demo, bench.

Errors a user can cause are printed as one line on stderr and exit with status 2;
nothing half-written is left behind.
"""

from __future__ import annotations

import argparse
import logging
import sys

from . import __version__
from .errors import ArmadaptError


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 2:
        raise argparse.ArgumentTypeError(f"must be at least 2, got {value}")
    return value


def _non_negative_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number >= 0, got {text!r}")
    return value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="armadapt", description=__doc__.splitlines()[0])
    parser.add_argument("--version", action="version", version=f"armadapt {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log what the library does")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    p = sub.add_parser("teach", help="turn recorded joint trajectories into a ProMP file")
    p.add_argument("demos", nargs="+", metavar="DEMO", help="CSV, NPZ or ROS bag files")
    p.add_argument("--robot", required=True, help="shipped robot name (panda, ur5, xarm7) or a robot TOML")
    p.add_argument("-o", "--output", required=True, metavar="OUT.promp.json")
    p.add_argument("--n-basis", type=_positive_int, default=7, help="basis functions per joint (default 7)")
    p.add_argument("--ridge", type=_non_negative_float, default=1e-6, help="ridge regularisation (default 1e-6)")
    p.add_argument("--plot", metavar="OUT.png", help="write a per-joint plot of the fit")
    p.add_argument("--topic", help="JointState topic of ROS bags with several")
    p.set_defaults(func=_cmd_teach)

    p = sub.add_parser("demo", help="the main job: every mode on the default scene, metrics, plots, replays")
    p.add_argument("-o", "--output", default="armadapt-demo", help="report folder (default armadapt-demo)")
    p.add_argument("--seeds", type=int, default=None, help="seeds per mode")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser("bench", help="the benchmarks behind BENCHMARKS.md")
    p.add_argument("sections", nargs="*", help="sections to run (default: all)")
    p.add_argument("--quick", action="store_true", help="fewer repetitions (a smoke test, not a measurement)")
    p.set_defaults(func=_cmd_bench)
    return parser


def _cmd_teach(args) -> int:
    from .robot import Robot
    from .teach import format_report, teach

    robot = Robot.load(args.robot)
    result = teach(args.demos, robot, args.output, n_basis=args.n_basis, ridge=args.ridge, plot=args.plot,
                   topic=args.topic)
    print(format_report(result, args.output))
    if args.plot:
        print(f"plot written to {args.plot}")
    return 0


def _cmd_demo(args) -> int:
    print("armadapt demo: not built yet. The simulation of the shared-workspace study lands with the "
          "adapter/simulation issue; until then try 'armadapt teach' and 'armadapt bench'.")
    return 0


def _cmd_bench(args) -> int:
    from .bench import run_bench

    return run_bench(args.sections, quick=args.quick)


def main(argv=None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, format="%(name)s: %(message)s")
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
