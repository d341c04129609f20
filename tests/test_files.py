"""Every loader refuses what it cannot use with one ArmadaptError naming the file: deep
nesting, other encodings, oversized files, the wrong container, typos in keys."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

import armadapt as aa
from armadapt.cli import main
from armadapt.errors import ArmadaptError
from armadapt.scene import Scene
from armadapt.sim.run import Run

LOADERS = {
    "promp": aa.ProMP.load,
    "human": aa.HumanPredictor.load,
    "scene": Scene.load,
    "run": Run.load,
    "robot": aa.Robot.load,
    "demo_csv": lambda p: aa.load_demos([p]),
    "demo_npz": lambda p: aa.load_demos([p]),
    "demo_bag": lambda p: aa.load_demos([p]),
}
SUFFIX = {"promp": ".json", "human": ".json", "scene": ".toml", "run": ".npz", "robot": ".toml", "demo_csv": ".csv",
          "demo_npz": ".npz", "demo_bag": ".bag"}


def _write(tmp_path: Path, kind: str, data: bytes) -> Path:
    path = tmp_path / f"file{SUFFIX[kind]}"
    path.write_bytes(data)
    return path


@pytest.mark.parametrize("kind", ["promp", "human"])
def test_json_nested_a_thousand_deep_is_refused(tmp_path, kind):
    path = _write(tmp_path, kind, b"[" * 100_000 + b"]" * 100_000)
    with pytest.raises(ArmadaptError, match=f"{path.name}.*nested too deeply"):
        LOADERS[kind](path)


@pytest.mark.parametrize("kind", ["promp", "human", "scene"])
def test_a_file_that_is_not_utf8_is_refused(tmp_path, kind):
    path = _write(tmp_path, kind, "name = 'caf\u00e9'".encode("latin-1"))
    with pytest.raises(ArmadaptError, match=f"{path.name}: not a UTF-8 text file"):
        LOADERS[kind](path)


def test_a_byte_order_mark_is_fine(tmp_path):
    promp = Scene.load("pick_place").load_motions()[0]
    path = tmp_path / "m.json"
    promp.save(path)
    path.write_bytes(b"\xef\xbb\xbf" + path.read_bytes())
    assert aa.ProMP.load(path).n_weights == promp.n_weights


def test_an_oversized_file_is_refused_before_it_is_read(tmp_path):
    path = tmp_path / "huge.json"
    with open(path, "wb") as f:
        f.truncate(65 * 2**20)  # sparse: no 65 MB written
    with pytest.raises(ArmadaptError, match="huge.json: ProMP file is 65 MB"):
        aa.ProMP.load(path)


def test_run_files_in_the_wrong_container_are_refused(tmp_path):
    npy = tmp_path / "arr.npz"
    with open(npy, "wb") as f:
        np.save(f, np.zeros(3))
    with pytest.raises(ArmadaptError, match="not a readable run file"):
        Run.load(npy)
    listed = tmp_path / "list.npz"
    np.savez(listed, header=np.array('["not", "a", "table"]'))
    with pytest.raises(ArmadaptError, match="header is a list"):
        Run.load(listed)
    assert main(["play", str(listed), "--html", str(tmp_path / "x.html")]) == 2
    assert not (tmp_path / "x.html").exists()


def test_typos_in_scene_keys_suggest_the_key(tmp_path):
    text = Scene.load("pick_place").path.read_text()
    base = Scene.load("pick_place").path.parent
    path = tmp_path / "s.toml"
    text = text.replace("pause_distance =", "pause_distanse =")
    path.write_text(text.replace('"pick_place/', f'"{base}/pick_place/'))
    with pytest.raises(ArmadaptError, match="human.pause_distanse: unknown key, did you mean 'pause_distance'"):
        Scene.load(path)


def test_a_negative_seed_is_a_usage_error(capsys):
    with pytest.raises(SystemExit) as exit_:
        main(["simulate", "pick_place", "--seed", "-5", "-o", "x.npz"])
    assert exit_.value.code == 2 and "must be at least 0" in capsys.readouterr().err


@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(kind=st.sampled_from(sorted(LOADERS)), data=st.binary(max_size=400) | st.text(max_size=200).map(str.encode))
@example(kind="human", data=b"Infinity")  # found by this test: AttributeError
@example(kind="demo_npz", data=b"")  # found by this test: EOFError
def test_any_bytes_load_or_fail_with_an_armadapt_error(tmp_path, kind, data):
    """2000 seeded cases over eight file formats: a file loads or fails with one
    ArmadaptError naming it, never a traceback."""
    path = _write(tmp_path, kind, data)
    try:
        LOADERS[kind](path)
    except ArmadaptError as exc:
        assert str(path) in str(exc) or path.name in str(exc)


# ------------------------------------------------------------ outputs
DEMOS = Path(__file__).parents[1] / "scenes" / "pick_place" / "demos"


def test_an_output_that_is_an_input_is_refused_before_anything_is_written(tmp_path, capsys):
    demo = tmp_path / "a.csv"
    demo.write_bytes((DEMOS / "F_to_E_00.csv").read_bytes())
    before = demo.read_bytes()
    assert main(["teach", str(demo), str(DEMOS / "F_to_E_01.csv"), "--robot", "panda", "-o", str(demo)]) == 2
    assert "is the input demo" in capsys.readouterr().err and demo.read_bytes() == before
    out = tmp_path / "m.json"
    assert main(["teach", str(demo), "--robot", "panda", "-o", str(out), "--plot", str(out)]) == 2
    assert "--plot" in capsys.readouterr().err and not out.exists()
    scene = tmp_path / "s.toml"
    scene.write_text("x = 1")
    assert main(["simulate", str(scene), "-o", str(scene)]) == 2 and scene.read_text() == "x = 1"
    run = tmp_path / "run.npz"
    run.write_bytes(b"not a run")
    assert main(["play", str(run), "--html", str(run)]) == 2 and run.read_bytes() == b"not a run"


def test_a_failed_plot_keeps_the_previous_promp_file(tmp_path, monkeypatch):
    from armadapt import teach as teach_module

    out, plot = tmp_path / "m.json", tmp_path / "m.png"
    demos = sorted(DEMOS.glob("F_to_E_0*.csv"))[:3]
    assert main(["teach", *map(str, demos), "--robot", "panda", "-o", str(out)]) == 0
    good = out.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(teach_module, "render_fit_plot", lambda *a: b"png")
    monkeypatch.setattr(Path, "write_bytes", broken)
    with pytest.raises(OSError, match="disk full"):
        teach_module.teach(demos, aa.Robot.load("panda"), out, ridge=1e-3, plot=plot)
    assert out.read_bytes() == good and not plot.exists()
    assert not list(tmp_path.glob(".*.tmp"))  # no temporary file left either


def test_stale_temporary_files_of_killed_writers_are_cleaned_by_the_next_write(tmp_path):
    import os
    import time

    from armadapt._io import STALE_TEMP_AGE, write_text_atomic

    target = tmp_path / "m.json"
    stale, fresh = tmp_path / ".m.json.abc123.tmp", tmp_path / ".m.json.def456.tmp"
    for p in (stale, fresh):
        p.write_text("half")
    old = time.time() - 2 * STALE_TEMP_AGE
    os.utime(stale, (old, old))
    write_text_atomic(target, "{}")
    assert not stale.exists() and fresh.exists()  # a writer still at work keeps its file


def test_teach_warns_when_the_demonstrations_are_two_motions(tmp_path, capsys):
    both = sorted(DEMOS.glob("F_to_E_0*.csv"))[:3] + sorted(DEMOS.glob("E_to_F_0*.csv"))[:3]
    assert main(["teach", *map(str, both), "--robot", "panda", "-o", str(tmp_path / "m.json")]) == 0
    assert "look like two different motions: 3 of 6" in capsys.readouterr().out
    one = sorted(DEMOS.glob("F_to_E_*.csv"))
    assert main(["teach", *map(str, one), "--robot", "panda", "-o", str(tmp_path / "n.json")]) == 0
    assert "different motions" not in capsys.readouterr().out


@pytest.mark.parametrize("change, message", [
    (lambda d: d.update(version=True), "unsupported version True"),
    (lambda d: d["basis"].update(type="fourier"), "basis.type must be \"normalized_rbf\""),
])
def test_a_promp_file_with_the_wrong_basis_or_version_type_is_refused(tmp_path, change, message):
    import json

    doc = Scene.load("pick_place").load_motions()[0].to_dict()
    change(doc)
    path = tmp_path / "m.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(ArmadaptError, match=message):
        aa.ProMP.load(path)


_WORDS = st.text(alphabet="abcxyz_-.0123456789/", min_size=1, max_size=12)
_VALUES = st.one_of(_WORDS, st.integers(-5, 10).map(str), st.floats(allow_nan=True, allow_infinity=True).map(str),
                    st.sampled_from(["", "-1", "0", "nan", "inf", "1e309", "1_0", "--", "-o"]))


@st.composite
def _bad_command_lines(draw, where: Path):
    """Argument lists of every command that must fail (a missing input, a bad option),
    with generated values for the options."""
    missing = str(where / ("missing-" + draw(_WORDS).replace("/", "_")))
    out = str(where / "out" / draw(st.sampled_from(["x.promp.json", "r.npz", "p.html", ""])))
    opt = draw(_VALUES)
    command = draw(st.sampled_from(["teach", "simulate", "play", "study", "scenes", "bench", "export", "nope"]))
    if command == "teach":
        return ["teach", missing, "--robot", draw(st.sampled_from(["panda", "robby", opt])), "-o", out,
                *draw(st.sampled_from([[], ["--n-basis", opt], ["--ridge", opt], ["--plot", out]]))]
    if command == "simulate":
        return ["simulate", missing, "--mode", draw(st.sampled_from(["spatial", "hybrid", opt])), "--seed",
                draw(st.sampled_from(["0", opt])), "-o", out]
    if command == "play":
        return ["play", missing, *draw(st.sampled_from([[], ["--speed", opt], ["--stride", opt], ["--html", out],
                                                          ["--at", opt]]))]
    if command == "study":
        return ["study", missing, *draw(st.sampled_from([["--seeds", opt], ["--modes", opt], ["--param", opt],
                                                          ["--workers", opt], []])), "-o", out]
    if command == "scenes":
        return ["scenes", "copy", "missing-" + draw(_WORDS).replace("/", "_"), "-o", out]
    if command == "export":
        return ["export", missing, "-o", draw(st.sampled_from([out, out + ".mcap", str(where / "bag")])),
                *draw(st.sampled_from([[], ["--joint-names", opt], ["--frame", opt]]))]
    if command == "bench":
        return ["bench", "nope-" + draw(_WORDS), *draw(st.sampled_from([[], ["--quick"]]))]
    return [command, opt]


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture],
          derandomize=True)
@given(data=st.data())
def test_bad_command_lines_are_one_line_errors_and_write_nothing(tmp_path, capsys, data):
    """Generated command lines over every command that cannot succeed (a missing input, a
    bad option value): exit 2, one message naming the problem, no traceback, nothing
    written."""
    args = data.draw(_bad_command_lines(tmp_path))
    before = sorted(p.name for p in tmp_path.rglob("*"))
    try:
        code = main(args)
    except SystemExit as exc:  # argparse's own usage errors
        code = exc.code
    err = capsys.readouterr().err
    assert code == 2, (args, err)
    assert "Traceback" not in err and err.strip(), (args, err)
    assert sorted(p.name for p in tmp_path.rglob("*")) == before, args
