"""``armadapt bench``: the sections run and print their tables; a wrong name is exit 2.

Speed itself is never asserted here (shared, noisy machines): BENCHMARKS.md records it.
"""

from armadapt.cli import main


def test_a_quick_section_prints_its_table(capsys):
    assert main(["bench", "temporal", "--quick"]) == 0
    out = capsys.readouterr().out
    assert "## Temporal scaling" in out
    assert "| phase_rate (profile: slowing) | median " in out
    assert "Machine: " in out


def test_an_unknown_section_is_named(capsys):
    assert main(["bench", "temporal", "nope"]) == 2
    err = capsys.readouterr().err
    assert "unknown bench section 'nope'" in err and "replay" in err


def test_steal_is_read_from_the_cpu_line(tmp_path):
    from armadapt.bench.harness import cpu_ticks

    stat = tmp_path / "stat"
    # user nice system idle iowait irq softirq steal guest guest_nice
    stat.write_text("cpu  100 0 50 800 10 0 5 35 0 0\ncpu0 50 0 25 400 5 0 2 18 0 0\n")
    assert cpu_ticks(str(stat)) == (35, 1000)
    stat.write_text("intr 1 2 3\n")
    assert cpu_ticks(str(stat)) is None
    stat.write_text("cpu  100 0 50 800\n")  # a kernel too old to count steal
    assert cpu_ticks(str(stat)) is None
    assert cpu_ticks(str(tmp_path / "missing")) is None


def test_the_steal_meter_gives_the_share_stolen_while_its_block_ran(tmp_path):
    from armadapt.bench.harness import StealMeter

    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 50 330 0 0 10 10 0 0\n")  # 500 ticks so far, 10 stolen
    with StealMeter(str(stat)) as steal:
        stat.write_text("cpu  300 0 60 580 0 0 10 50 0 0\n")  # 1000 ticks, 50 stolen: 40 of the 500
    assert steal.share == 40 / 500
    with StealMeter(str(tmp_path / "missing")) as steal:
        pass
    assert steal.share is None
    with StealMeter() as steal:  # this machine's own, where it has one
        sum(i * i for i in range(200_000))
    assert steal.share is None or 0.0 <= steal.share <= 1.0


def test_the_loop_probes_run_the_same_work_at_any_rate():
    import numpy as np

    from armadapt.bench.loop import _fixed_arithmetic, probe_loop

    x = np.linspace(0.0, 1.0, 64)
    expected = sum(np.sin(x[i] * r) for r in range(30) for i in range(64))
    assert np.isclose(_fixed_arithmetic(x, 30), expected, rtol=1e-12)
    for probe in ("empty", "arithmetic", "output"):
        out = probe_loop(1000.0, 0.05, probe)
        assert len(out["steps"]) == 50 and np.all(out["steps"] > 0) and out["period"] == 1e-3
