import json

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.cli import main


def _write_demo(path, robot, seed, n=120, shift=0.0):
    rng = np.random.default_rng(seed)
    t = np.linspace(0, rng.uniform(2, 3), n)
    s = t / t[-1]
    goal = robot.home + np.array([0.4, 0.2, -0.3, 0.3, 0.2, -0.2, 0.3]) + 0.05 * rng.standard_normal(7)
    q = robot.home + np.outer(10 * s**3 - 15 * s**4 + 6 * s**5, goal - robot.home) + shift
    lines = ["time," + ",".join(robot.joint_names)]
    lines += [",".join(repr(float(v)) for v in (tt, *row)) for tt, row in zip(t, q)]
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.fixture
def demo_files(tmp_path, panda):
    return [_write_demo(tmp_path / f"d{i}.csv", panda, i) for i in range(6)]


def test_teach_writes_promp_plot_and_report(tmp_path, demo_files, capsys):
    out, png = tmp_path / "m.promp.json", tmp_path / "m.png"
    code = main(["teach", *map(str, demo_files), "--robot", "panda", "-o", str(out), "--plot", str(png),
                 "--n-basis", "9"])
    assert code == 0
    promp = aa.ProMP.load(out)
    assert promp.n_basis == 9 and promp.joint_names[0] == "panda_joint1"
    assert json.loads(out.read_text())["source"]["demos"][0].endswith("d0.csv")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10000
    report = capsys.readouterr().out
    assert "demos used      : 6" in report and "panda_joint7" in report and "inside 2 sigma" in report


def _assert_fails_cleanly(args, tmp_path, capsys, message):
    before = set(tmp_path.iterdir())
    assert main(args) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
    assert set(tmp_path.iterdir()) == before  # no output, no temp file


def test_teach_errors(tmp_path, demo_files, capsys):
    out = str(tmp_path / "m.promp.json")
    _assert_fails_cleanly(["teach", str(demo_files[0]), "--robot", "panda", "-o", out], tmp_path, capsys,
                          "at least 2 demonstrations")
    _assert_fails_cleanly(["teach", *map(str, demo_files), "--robot", "robby", "-o", out], tmp_path, capsys,
                          "unknown robot 'robby'")
    _assert_fails_cleanly(["teach", *map(str, demo_files), "--robot", "panda", "-o",
                           str(tmp_path / "missing" / "m.json")], tmp_path, capsys, "does not exist")
    outside = _write_demo(tmp_path / "outside.csv", aa.Robot.load("panda"), 9, shift=5.0)
    _assert_fails_cleanly(["teach", *map(str, demo_files), str(outside), "--robot", "panda", "-o", out], tmp_path,
                          capsys, "outside its limits")


def test_teach_unwritable_folder(tmp_path, demo_files, capsys):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        import os
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user that can write anywhere")
        assert main(["teach", *map(str, demo_files), "--robot", "panda", "-o", str(locked / "m.json")]) == 2
        assert "not writable" in capsys.readouterr().err
    finally:
        locked.chmod(0o700)


@settings(max_examples=10, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(bad_line=st.text(alphabet="0123456789.,-enaif ", min_size=0, max_size=40))
def test_teach_with_a_corrupted_demo_exits_2_without_output(tmp_path, demo_files, capsys, bad_line):
    broken = tmp_path / "broken.csv"
    lines = demo_files[0].read_text().splitlines()
    lines.insert(5, bad_line)
    broken.write_text("\n".join(lines) + "\n")
    out = tmp_path / "fuzz.promp.json"
    code = main(["teach", *map(str, demo_files[1:]), str(broken), "--robot", "panda", "-o", str(out)])
    if code == 0:
        assert aa.ProMP.load(out).n_basis == 7
        out.unlink()
    else:
        assert code == 2 and not out.exists()
        assert "broken.csv" in capsys.readouterr().err
