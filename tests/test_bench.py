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
