"""The package root: every public name, imported on first use."""

import subprocess
import sys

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
