"""A meshcat window that records instead of sending, and the offline HTML it makes.

:class:`RecordingWindow` stands in for meshcat's ``ViewerWindow``: anything that draws
into a ``meshcat.Visualizer`` (Pinocchio's ``MeshcatVisualizer`` included) can draw
into it unchanged. It keeps the scene the way meshcat's own server does (a later
``set_object`` on a path replaces the earlier one, ``delete`` drops a subtree), and
:meth:`RecordingWindow.html` turns it into one self-contained page: meshcat's viewer
script inlined, the commands msgpack-encoded, length-prefixed, gzip-compressed and
base64-embedded, decoded in the page with the browser's own ``DecompressionStream``
(no network access, no server; any browser from 2023 on).
"""

from __future__ import annotations

import base64
import gzip
import html as html_escape
import struct
from pathlib import Path

import meshcat
import umsgpack

VIEWER_JS = Path(meshcat.__file__).parent / "viewer" / "dist" / "main.min.js"

_PAGE = """<!DOCTYPE html>
<html>
<head>
<meta charset="utf-8">
<title>{title}</title>
<style>
body {{ margin: 0; }}
#meshcat-pane {{ width: 100vw; height: 100vh; overflow: hidden; }}
#armadapt-caption {{ position: absolute; left: 8px; top: 8px; max-width: 60vw; padding: 6px 9px;
  font: 13px/1.35 sans-serif; color: #fff; background: rgba(0, 0, 0, 0.5); border-radius: 4px;
  pointer-events: none; white-space: pre-line; }}
</style>
</head>
<body>
<div id="meshcat-pane"></div>
<div id="armadapt-caption">{caption}</div>
<script>
{viewer_js}
</script>
<script id="armadapt-scene" type="application/octet-stream">{payload}</script>
<script>
var viewer = new MeshCat.Viewer(document.getElementById("meshcat-pane"));
window.armadaptReady = (async function () {{
  const text = atob(document.getElementById("armadapt-scene").textContent.trim());
  const packed = new Uint8Array(text.length);
  for (let i = 0; i < text.length; i++) packed[i] = text.charCodeAt(i);
  const stream = new Blob([packed]).stream().pipeThrough(new DecompressionStream("gzip"));
  const bytes = new Uint8Array(await new Response(stream).arrayBuffer());
  const view = new DataView(bytes.buffer);
  let at = 0, count = 0;
  while (at < bytes.length) {{
    const n = view.getUint32(at, true);
    viewer.handle_command_bytearray(bytes.slice(at + 4, at + 4 + n));
    at += 4 + n;
    count++;
  }}
  document.body.dataset.commands = count;
  // replay.html#t=12.5 opens at that moment, frozen (timeScale 0 in the controls resumes)
  const moment = /[#&]t=([0-9.]+)/.exec(location.hash);
  if (moment && viewer.animator.actions.length) {{
    viewer.animator.seek(parseFloat(moment[1]));
    viewer.animator.mixer.timeScale = 0;
  }}
  return count;
}})();
</script>
</body>
</html>
"""


def pack(command: dict) -> bytes:
    """msgpack bytes of a lowered meshcat command (floats as float32: a viewer needs no more)."""
    return umsgpack.packb(command, force_float_precision="single")


class RecordingWindow:
    """Duck-typed ``meshcat.visualizer.ViewerWindow`` that keeps the scene in memory."""

    def __init__(self):
        self._objects: dict[str, bytes] = {}  # path -> set_object
        self._transforms: dict[str, bytes] = {}
        self._properties: dict[str, list[bytes]] = {}
        self._animation: bytes | None = None
        self.web_url = None

    def send(self, command) -> None:
        data = command.lower() if hasattr(command, "lower") else command
        kind, path = data["type"], data.get("path", "")
        blob = pack(data)
        if kind == "set_object":
            self._objects[path] = blob
            self._properties.pop(path, None)
        elif kind == "set_transform":
            self._transforms[path] = blob
        elif kind == "set_property":
            self._properties.setdefault(path, []).append(blob)
        elif kind == "set_animation":
            self._animation = blob
        elif kind == "delete":
            self._delete(path)
        # capture_image and the like have no meaning for a recording

    def _delete(self, path: str) -> None:
        prefix = path.rstrip("/") + "/"
        for table in (self._objects, self._transforms, self._properties):
            for key in [k for k in table if k == path or k.startswith(prefix)]:
                del table[key]

    def commands(self) -> list[bytes]:
        """The scene as a command list: objects, then properties and transforms, the
        animation last (its tracks bind to objects that must exist)."""
        out = list(self._objects.values())
        for blobs in self._properties.values():
            out.extend(blobs)
        out.extend(self._transforms.values())
        if self._animation is not None:
            out.append(self._animation)
        return out

    def html(self, title: str = "armadapt replay", caption: str = "") -> str:
        """The self-contained page (see the module docstring)."""
        stream = b"".join(struct.pack("<I", len(c)) + c for c in self.commands())
        payload = base64.b64encode(gzip.compress(stream, compresslevel=6, mtime=0)).decode("ascii")
        return _PAGE.format(title=html_escape.escape(title), caption=html_escape.escape(caption),
                            viewer_js=VIEWER_JS.read_text(encoding="utf-8"), payload=payload)

    # meshcat's ViewerWindow API that a recording has no use for
    def open(self):
        return self

    def wait(self):
        return ""

    def close(self):
        pass


def decode_payload(page: str) -> list[dict]:
    """The commands embedded in a page written by :meth:`RecordingWindow.html` (for tests
    and tools that inspect a replay without a browser)."""
    start = page.index('id="armadapt-scene"')
    start = page.index(">", start) + 1
    end = page.index("</script>", start)
    stream = gzip.decompress(base64.b64decode(page[start:end].strip()))
    out, at = [], 0
    while at < len(stream):
        (n,) = struct.unpack_from("<I", stream, at)
        out.append(umsgpack.unpackb(stream[at + 4:at + 4 + n]))
        at += 4 + n
    return out
