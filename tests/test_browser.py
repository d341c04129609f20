"""The HTML replay in a real headless Chromium: it loads offline and draws the robot.

Skipped where no Chromium is installed, unless ``ARMADAPT_REQUIRE_CHROMIUM=1`` (as in
``.ci/run``, which installs Debian's ``chromium``): then a missing browser fails.
"""

from __future__ import annotations

import os
import time
from pathlib import Path

import meshcat
import numpy as np
import pytest
from helpers import synthetic_run
from PIL import Image

from armadapt.errors import ArmadaptError
from armadapt.viz.browser import Chromium, find_chromium, screenshot
from armadapt.viz.recording import RecordingWindow, decode_payload
from armadapt.viz.replay import write_html

if find_chromium() is None:
    if os.environ.get("ARMADAPT_REQUIRE_CHROMIUM") == "1":
        raise RuntimeError("ARMADAPT_REQUIRE_CHROMIUM=1 but no Chromium is installed")
    pytest.skip("no Chromium installed", allow_module_level=True)

SIZE = (800, 600)


def pixels(png) -> np.ndarray:
    return np.asarray(Image.open(png).convert("RGB"), dtype=float)


@pytest.fixture(scope="module")
def replay(panda, tmp_path_factory):
    return write_html(synthetic_run(panda), tmp_path_factory.mktemp("replay") / "replay.html")


@pytest.fixture(scope="module")
def empty_scene(tmp_path_factory):
    """meshcat's own background, grid and axes, nothing else."""
    window = RecordingWindow()
    meshcat.Visualizer(window=window)
    path = tmp_path_factory.mktemp("empty") / "empty.html"
    path.write_text(window.html("empty"))
    return path


def test_the_replay_draws_the_robot_one_second_after_loading(replay, empty_scene, tmp_path):
    shot = pixels(screenshot(replay, tmp_path / "replay.png", size=SIZE, wait=1.0))
    empty = pixels(screenshot(empty_scene, tmp_path / "empty.png", size=SIZE, wait=1.0))
    blank_page = tmp_path / "blank.html"
    blank_page.write_text("<!DOCTYPE html><html><body></body></html>")
    blank = pixels(screenshot(blank_page, tmp_path / "blank.png", size=SIZE, wait=1.0))
    assert shot.shape == (SIZE[1], SIZE[0], 3)
    assert blank.var() < 1.0  # an empty page is one colour
    assert shot.var() > 100.0
    # the robot, table and markers: a large part of the picture differs from meshcat's empty scene
    changed = np.abs(shot - empty).max(axis=2) > 40
    assert changed.mean() > 0.05
    # and the white robot shows: bright grey pixels the blue sky and grid never have
    whiteish = (shot.min(axis=2) > 170) & (shot.max(axis=2) - shot.min(axis=2) < 25)
    empty_whiteish = (empty.min(axis=2) > 170) & (empty.max(axis=2) - empty.min(axis=2) < 25)
    assert whiteish.mean() > 0.01 and whiteish.mean() > 10 * empty_whiteish.mean()


def test_the_page_feeds_every_command_to_the_viewer(replay):
    """The page decodes its own payload in the browser (DecompressionStream) and says how
    many commands it handed to meshcat; it asks for nothing over the network."""
    with Chromium(size=SIZE) as page:
        page.call("Network.enable")
        page.open(replay.resolve().as_uri())
        fed = page.evaluate("document.body.dataset.commands")
        resources = page.evaluate("performance.getEntriesByType('resource').map(e => e.name)")
    assert int(fed) == len(decode_payload(replay.read_text()))
    assert [url for url in resources if not url.startswith(("data:", "blob:"))] == []


def test_the_browser_is_gone_after_use(tmp_path):
    blank = tmp_path / "blank.html"
    blank.write_text("<!DOCTYPE html><html><body>hi</body></html>")
    with Chromium(size=SIZE) as page:
        page.open(blank.resolve().as_uri())
        assert page.evaluate("document.body.textContent") == "hi"
        group = page.process.pid
        assert live_processes(group)
    deadline = time.monotonic() + 10.0  # SIGKILL is delivered at once, dying takes a moment
    while live_processes(group) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert live_processes(group) == []


def live_processes(group: int) -> list[int]:
    """Processes of a process group that are not zombies (Linux /proc)."""
    found = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[2]) == group and fields[0] != "Z":
            found.append(int(stat.parent.name))
    return found


def test_a_page_error_is_reported(tmp_path):
    blank = tmp_path / "blank.html"
    blank.write_text("<!DOCTYPE html><html><body></body></html>")
    with Chromium(size=SIZE) as page:
        page.open(blank.resolve().as_uri())
        with pytest.raises(ArmadaptError, match="no_such_function"):
            page.evaluate("no_such_function()")


def test_a_moment_can_be_opened_directly(replay, tmp_path):
    """replay.html#t=... opens frozen at that moment: two shots of different moments differ."""
    early = pixels(screenshot(replay, tmp_path / "a.png", size=SIZE, wait=1.0, moment=0.0))
    late = pixels(screenshot(replay, tmp_path / "b.png", size=SIZE, wait=1.0, moment=0.55))
    assert (np.abs(early - late).max(axis=2) > 40).mean() > 0.002
