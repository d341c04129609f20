"""The recording meshcat window and the page it writes."""

from __future__ import annotations

import re

import meshcat
import meshcat.geometry as mg
import numpy as np
import umsgpack

from armadapt.viz.recording import RecordingWindow, decode_payload

# XML namespace identifiers (inside three.js and Collada files) are names, not fetches
NAMESPACES = {"http://www.w3.org/1999/xhtml", "http://www.collada.org/2005/11/COLLADASchema",
              "http://www.w3.org/2001/XMLSchema-instance", "http://www.w3.org/2000/svg"}


# meshcat's Viewer.connect() builds ws://${location.host}; the replay never calls it
CONNECT_TEMPLATE = "ws://${location.host}`"


def network_urls(text: str) -> set[str]:
    found = set(re.findall(r"(?:https?|wss?)://[^\s\"'<>)]+", text))
    return found - NAMESPACES - {CONNECT_TEMPLATE}


def _scene():
    window = RecordingWindow()
    vis = meshcat.Visualizer(window=window)
    vis["a"].set_object(mg.Sphere(0.1))
    vis["a"].set_transform(np.eye(4))
    vis["b/c"].set_object(mg.Box([1, 1, 1]))
    vis["b/c"].set_property("visible", False)
    return window, vis


def _decoded(window):
    return [umsgpack.unpackb(c) for c in window.commands()]


def test_later_objects_replace_earlier_ones_and_delete_drops_a_subtree():
    window, vis = _scene()
    vis["a"].set_object(mg.Sphere(0.2))
    spheres = [c for c in _decoded(window) if c["type"] == "set_object" and c["path"] == "/meshcat/a"]
    assert len(spheres) == 1 and spheres[0]["object"]["geometries"][0]["radius"] == np.float32(0.2)
    vis["b"].delete()
    assert not [c for c in _decoded(window) if c["path"].startswith("/meshcat/b")]


def test_a_new_object_drops_the_old_objects_properties():
    window, vis = _scene()
    vis["b/c"].set_object(mg.Box([2, 2, 2]))
    assert not [c for c in _decoded(window) if c["type"] == "set_property"]


def test_animation_comes_last():
    window, vis = _scene()
    window.send({"type": "set_animation", "path": "", "animations": [], "options": {}})
    vis["z"].set_object(mg.Sphere(0.1))
    assert _decoded(window)[-1]["type"] == "set_animation"


def test_page_round_trips_its_commands_and_fetches_nothing():
    window, _ = _scene()
    page = window.html("t <&> t", "line one\nline two")
    assert decode_payload(page) == _decoded(window)
    assert not network_urls(page)
    assert ".connect(" not in page.split("</script>", 1)[1]  # nothing after meshcat's script connects
    assert not re.search(r"<(?:script|link|img|iframe)[^>]+(?:src|href)=", page)
    assert "t &lt;&amp;&gt; t" in page
