"""The simulated study on the default scene: what the paper found, and safety."""

import numpy as np
import pytest

from armadapt.cli import main
from armadapt.sim.run import Run
from armadapt.sim.runner import MODES, simulate

SEEDS = (0, 1, 2)  # the demo runs more; these three keep the suite short


@pytest.fixture(scope="module")
def study():
    return {mode: [simulate("pick_place", mode, seed) for seed in SEEDS] for mode in MODES}


def test_without_adaptation_the_arm_comes_inside_the_margin(study):
    inside = [r.metrics["time_in_margin"] > 0 for r in study["none"]]
    assert sum(inside) >= 2  # most runs: the scene really puts the arm in the person's way


# Motions arrive where they were taught to: the robot refills box E, from which the
# person takes parts, so no deformation keeps the margin while the person is at E:
# spatial mode reports it and goes on under the speed-and-separation monitor (measured:
# 0.6 of the none mode's time over these seeds); hybrid and temporal stop short. The
# shares move from seed to seed (a run is chaotic: one replan ending sooner changes what
# follows). Measured on 2026-12-17 over seeds 0-7 (none 13.8 s in the margin): spatial
# 0.43, temporal 0.19, hybrid 0.26 (0.32 before two stalled starts agreeing ended a
# search); over these three seeds hybrid 0.26 (0.18 before).
SHARE_OF_NONE = {"spatial": 0.75, "temporal": 0.25, "hybrid": 0.35}


@pytest.mark.parametrize("mode", ["spatial", "temporal", "hybrid"])
def test_adaptive_modes_have_no_contacts_and_far_less_time_in_margin(study, mode):
    assert all(r.metrics["contacts"] == 0 for r in study[mode])
    none = sum(r.metrics["time_in_margin"] for r in study["none"])
    ours = sum(r.metrics["time_in_margin"] for r in study[mode])
    assert ours <= SHARE_OF_NONE[mode] * none


@pytest.mark.parametrize("mode", ["none", "spatial", "temporal", "hybrid"])
def test_every_finished_motion_delivers_its_part(study, mode):
    for run in study[mode]:
        assert run.metrics["delivered"] == run.metrics["robot_motions"] > 0
        assert run.metrics["end_error_max"] <= 0.015


@pytest.mark.parametrize("mode", ["none", "spatial", "temporal", "hybrid"])
def test_every_command_stream_is_one_a_real_arm_accepts(study, mode):
    """Finite differences of the recorded commands at the control rate, over the limits."""
    for run in study[mode]:
        q = run["q"]
        assert run.metrics["velocity_ratio"] > 0.05  # it moved
        for name in ("velocity", "acceleration", "jerk"):
            assert run.metrics[f"{name}_ratio"] <= 1.0 + 1e-9, (name, run.metrics[f"{name}_ratio"])
        assert len(q) > 100


def test_temporal_scaling_finishes_fewer_motions_than_spatial_deformation(study):
    temporal = sum(r.metrics["robot_motions"] for r in study["temporal"])
    spatial = sum(r.metrics["robot_motions"] for r in study["spatial"])
    assert temporal < spatial


def test_every_adaptive_run_replans_throughout(study):
    for mode in ("spatial", "temporal", "hybrid"):
        for run in study[mode]:
            assert run.metrics["replans"] > 100  # (their wall-clock times are armadapt bench's business)


def test_run_files_round_trip(study, tmp_path):
    run = study["hybrid"][0]
    path = run.save(tmp_path / "run.npz")
    back = Run.load(path)
    assert back.metrics == run.metrics and back.mode == "hybrid"
    for name in ("t", "q", "separation", "prediction_points", "plan_weights"):
        assert np.array_equal(back[name], run[name])
    # every 2nd of 30 steps; a whole-arm forecast keeps 10 particles' every sphere (hand, forearm, upper arm)
    parts = len(back.header["forecast_radii"])
    assert parts == 7 and back.header["forecast_radii"][0] >= back.header["forecast_radius"] > 0  # hand first
    assert back["prediction_points"].shape[1:] == (15, 10 * parts, 3)
    assert set(back.metrics) >= {"min_separation", "time_in_margin", "contacts", "robot_motions", "robot_idle",
                                 "human_idle", "replan_median", "replan_p99"}


def test_simulate_command(tmp_path, capsys):
    out = tmp_path / "run.npz"
    assert main(["simulate", "pick_place", "--mode", "temporal", "--seed", "4", "--cycles", "1", "-o",
                 str(out)]) == 0
    assert Run.load(out).mode == "temporal"
    assert "run written to" in capsys.readouterr().out
    assert main(["simulate", str(tmp_path / "nope.toml"), "-o", str(tmp_path / "x.npz")]) == 2
    assert "scene file not found" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()
    (tmp_path / "bad.npz").write_bytes(b"junk")
    from armadapt.errors import RunFileError
    with pytest.raises(RunFileError, match="not a readable run file"):
        Run.load(tmp_path / "bad.npz")
