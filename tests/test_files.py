"""Every loader refuses what it cannot use with one ArmadaptError naming the file: deep
nesting, other encodings, oversized files, the wrong container, typos in keys."""

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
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
}
SUFFIX = {"promp": ".json", "human": ".json", "scene": ".toml", "run": ".npz"}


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


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(kind=st.sampled_from(sorted(LOADERS)), data=st.binary(max_size=400) | st.text(max_size=200).map(str.encode))
def test_any_bytes_load_or_fail_with_an_armadapt_error(tmp_path, kind, data):
    path = _write(tmp_path, kind, data)
    try:
        LOADERS[kind](path)
    except ArmadaptError as exc:
        assert str(path) in str(exc) or path.name in str(exc)
