"""The package root: every public name, imported on first use."""

import subprocess
import sys
from pathlib import Path

import armadapt as aa


def test_the_root_exports_every_public_name():
    from armadapt.scene import Scene
    from armadapt.sim.run import Run
    from armadapt.sim.runner import simulate

    assert aa.Scene is Scene and aa.Run is Run and aa.simulate is simulate
    for name in aa.__all__:
        assert getattr(aa, name) is not None
    assert set(aa.__all__) <= set(dir(aa))


def test_importing_the_package_or_asking_for_help_loads_no_heavy_module():
    """``import armadapt`` and ``armadapt --help`` stay light: no Pinocchio, Coal, SciPy
    or numba until a name that needs them is used (module counts, not times)."""
    heavy = ("pinocchio", "coal", "scipy", "numba", "matplotlib", "meshcat")
    code = ("import sys, armadapt, armadapt.cli; "
            "import contextlib, io\n"
            "with contextlib.redirect_stdout(io.StringIO()):\n"
            "    try: armadapt.cli.main(['--help'])\n"
            "    except SystemExit: pass\n"
            f"print(sorted(m for m in {heavy!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
    code = "import sys, armadapt; armadapt.Robot; print('pinocchio' in sys.modules)"
    assert subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=True).stdout.strip() == "True"


def test_the_package_says_it_is_typed():
    from importlib.resources import files

    assert files("armadapt").joinpath("py.typed").is_file()


def test_verbose_flags_turn_on_the_library_s_loggers(tmp_path):
    """``-v`` logs what happens (INFO: the robot loaded, the fit), ``-vv`` also DEBUG."""
    from pathlib import Path

    demos = sorted((Path(__file__).parents[1] / "scenes" / "pick_place" / "demos").glob("F_to_E_0*.csv"))[:3]
    out = tmp_path / "m.json"
    code = ("import sys, logging; from armadapt.cli import main; "
            "sys.exit(main(sys.argv[1:]))")
    args = [sys.executable, "-c", code, "teach", *map(str, demos), "--robot", "panda", "-o", str(out)]
    quiet = subprocess.run(args, capture_output=True, text=True, check=True)
    assert "armadapt.teach" not in quiet.stderr
    loud = subprocess.run(args[:3] + ["-v"] + args[3:], capture_output=True, text=True, check=True)
    assert "armadapt.teach: fitted 3 demonstrations of 7 joints" in loud.stderr
    assert "armadapt.robot: panda: 7 joints" in loud.stderr


def test_a_replan_is_logged_at_debug_level(caplog):
    import logging

    import numpy as np

    from armadapt.scene import Scene

    robot, motions = aa.Robot.load("panda"), Scene.load("pick_place").load_motions()
    with caplog.at_level(logging.DEBUG, logger="armadapt"):
        adapter = aa.Adapter(robot, motions, aa.HumanPredictor(), "hybrid")
        for k in range(12):
            adapter.step(0.01 * (k + 1), np.array([1.2, 0.0, 0.3]))
        adapter.close()
    assert any(r.name == "armadapt.replan" and "replan" in r.getMessage() for r in caplog.records)


def test_scenes_lists_and_copies_a_working_scene(tmp_path, capsys):
    from armadapt.cli import main
    from armadapt.sim.runner import simulate

    assert main(["scenes"]) == 0
    assert "pick_place" in capsys.readouterr().out
    assert main(["scenes", "pick_place", "-o", str(tmp_path / "cell")]) == 0
    copied = tmp_path / "cell" / "pick_place.toml"
    assert len(list((tmp_path / "cell" / "pick_place" / "demos").glob("*.csv"))) >= 2
    run = simulate(copied, "none", 0, shared_cycles=1)  # its own motions, from the copy
    assert run.metrics["robot_motions"] >= 1 and str(tmp_path) in run.header["motion_files"][0]
    assert main(["scenes", "pick_place", "-o", str(tmp_path / "cell")]) == 2  # nothing overwritten
    assert "exists already" in capsys.readouterr().err


def test_the_control_loop_example_ships_and_runs():
    out = subprocess.run([sys.executable, "-m", "armadapt.examples.control_loop", "--rate", "100", "--seconds", "2",
                          "--fast"], capture_output=True, text=True, check=True, timeout=300).stdout
    assert "200 cycles at 100 Hz" in out and "largest ratio to the limits" in out


def test_the_control_loop_example_runs_from_tools_at_1khz():
    """``tools/control_loop_example.py --rate 1000`` (the name the issue gives it) runs the
    same loop: 1 kHz commands, markers at 100 Hz, its cycle statistics printed."""
    script = Path(__file__).resolve().parents[1] / "tools" / "control_loop_example.py"
    out = subprocess.run([sys.executable, str(script), "--rate", "1000", "--seconds", "1", "--fast"],
                         capture_output=True, text=True, check=True, timeout=300).stdout
    assert "1000 cycles at 1000 Hz" in out and "overran" in out and "largest ratio to the limits" in out
