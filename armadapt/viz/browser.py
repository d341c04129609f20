"""Headless Chromium over the DevTools protocol: screenshots and page queries.

Chromium runs with the GPU off (WebGL on SwiftShader, the software rasteriser), the
sandbox off (containers), background networking, component updates and sync off, and a
throwaway profile. It is driven over ``--remote-debugging-pipe`` (JSON messages ended by
NUL on file descriptors 3 and 4, standard library only) rather than with the one-shot
``--screenshot --virtual-time-budget`` switches: those hang at random on a WebGL page
that renders continuously (measured: 6 of 10 runs of Chromium 150 on a replay never
exited), whereas over the protocol we wait for what we need and nothing else: the page
loaded, its replay fed to the viewer (``window.armadaptReady``), ``wait`` seconds, two
animation frames, then ``Page.captureScreenshot``.
"""

from __future__ import annotations

import base64
import fcntl
import json
import os
import select
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

from .._io import write_bytes_atomic
from ..errors import ArmadaptError

BROWSERS = ("chromium", "chromium-browser", "google-chrome", "google-chrome-stable")
FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader",
         "--disable-background-networking", "--disable-component-update", "--disable-sync",
         "--disable-default-apps", "--no-first-run", "--no-default-browser-check", "--hide-scrollbars",
         "--mute-audio")

# resolves once a replay page has handed its commands to meshcat (at once on other pages)
READY = "Promise.resolve(window.armadaptReady)"
# ``wait`` ms of page time, then two animation frames: the next frame shows the scene
SETTLE = "new Promise(r => setTimeout(() => requestAnimationFrame(() => requestAnimationFrame(() => r(0))), {ms}))"


def find_chromium() -> str | None:
    """Path of a Chromium-family browser (``$ARMADAPT_CHROMIUM`` first), or None."""
    override = os.environ.get("ARMADAPT_CHROMIUM")
    if override:
        return override
    for name in BROWSERS:
        found = shutil.which(name)
        if found:
            return found
    return None


class Chromium:
    """One headless Chromium with one page, driven over the DevTools pipe.

    ``with Chromium(size=(w, h)) as page: page.open(url); page.evaluate("1+1")``.
    Every call waits at most ``timeout`` seconds (wall clock) in all; on any failure the
    browser's whole process group is killed, so nothing is left running.
    """

    def __init__(self, *, size=(1200, 800), timeout: float = 120.0, browser: str | None = None):
        self.browser = browser or find_chromium()
        if self.browser is None:
            raise ArmadaptError("no Chromium found (install chromium or set ARMADAPT_CHROMIUM)")
        self.size = (int(size[0]), int(size[1]))
        self.deadline = time.monotonic() + timeout
        self.timeout = timeout
        self._next_id = 0
        self._buffer = b""
        self._session = None
        self._work = tempfile.TemporaryDirectory(prefix="armadapt-chromium-")
        self._start()

    # -- process and pipe --------------------------------------------------------------
    def _start(self) -> None:
        to_child, self._send_fd = os.pipe()
        self._recv_fd, from_child = os.pipe()

        def as_fds_3_and_4():  # runs in the child between fork and exec
            high = [fcntl.fcntl(fd, fcntl.F_DUPFD, 10) for fd in (to_child, from_child)]  # may be 3 or 4 now
            for target, fd in zip((3, 4), high, strict=True):
                os.dup2(fd, target)
                os.set_inheritable(target, True)
            # every other descriptor Python opened is non-inheritable (PEP 446)

        cmd = [self.browser, *FLAGS, "--remote-debugging-pipe", f"--user-data-dir={Path(self._work.name) / 'profile'}",
               f"--window-size={self.size[0]},{self.size[1]}", "about:blank"]
        self._log = Path(self._work.name) / "stderr.log"  # a file: a full pipe would stall Chromium
        try:
            with open(self._log, "wb") as log:
                self.process = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                                stderr=log, preexec_fn=as_fds_3_and_4, start_new_session=True,
                                                close_fds=False)  # else 3 and 4 close after preexec_fn
        except OSError as error:
            self._work.cleanup()
            raise ArmadaptError(f"cannot start {self.browser}: {error}") from None
        finally:
            os.close(to_child)
            os.close(from_child)

    def close(self) -> None:
        """Ask the browser to quit, then make sure its whole process group is gone."""
        if getattr(self, "process", None) is None:
            return
        try:
            if self.process.poll() is None:
                try:
                    self._write({"id": self._take_id(), "method": "Browser.close"})
                    self.process.wait(timeout=10)
                except (OSError, subprocess.TimeoutExpired):
                    pass
        finally:
            try:
                os.killpg(self.process.pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
            self.process.wait()
            for fd in (self._send_fd, self._recv_fd):
                os.close(fd)
            self.process = None
            self._work.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def _take_id(self) -> int:
        self._next_id += 1
        return self._next_id

    def _write(self, message: dict) -> None:
        os.write(self._send_fd, json.dumps(message).encode() + b"\0")

    def _read_message(self) -> dict:
        while b"\0" not in self._buffer:
            left = self.deadline - time.monotonic()
            if left <= 0:
                raise ArmadaptError(f"{self.browser} did not answer within {self.timeout:.0f} s")
            ready, _, _ = select.select([self._recv_fd], [], [], left)
            if not ready:
                continue
            chunk = os.read(self._recv_fd, 1 << 20)
            if not chunk:
                raise ArmadaptError(f"{self.browser} quit unexpectedly: {self._stderr()}")
            self._buffer += chunk
        message, _, self._buffer = self._buffer.partition(b"\0")
        return json.loads(message)

    def _stderr(self) -> str:
        lines = self._log.read_text(errors="replace").strip().splitlines()
        return "\n".join(lines[-5:])

    def call(self, method: str, *, page: bool = True, **params) -> dict:
        """Send one DevTools command (to the page's session unless ``page=False``) and
        return its result; events that arrive meanwhile are dropped."""
        message = {"id": self._take_id(), "method": method, "params": params}
        if page:
            message["sessionId"] = self._page_session()
        self._write(message)
        while True:
            answer = self._read_message()
            if answer.get("id") == message["id"]:
                break
        if "error" in answer:
            raise ArmadaptError(f"Chromium {method} failed: {answer['error'].get('message', answer['error'])}")
        return answer.get("result", {})

    def _page_session(self) -> str:
        if self._session is None:
            target = self.call("Target.createTarget", page=False, url="about:blank")["targetId"]
            self._session = self.call("Target.attachToTarget", page=False, targetId=target, flatten=True)["sessionId"]
            width, height = self.size
            self.call("Emulation.setDeviceMetricsOverride", width=width, height=height, deviceScaleFactor=1,
                      mobile=False)
        return self._session

    # -- page ----------------------------------------------------------------------------
    def open(self, url: str) -> None:
        """Navigate and wait until the document has loaded and a replay has been fed."""
        answer = self.call("Page.navigate", url=url)
        if answer.get("errorText"):
            raise ArmadaptError(f"Chromium could not open {url}: {answer['errorText']}")
        while self.evaluate("document.readyState") != "complete" or self.evaluate("location.href") != url:
            time.sleep(0.02)
            if time.monotonic() > self.deadline:
                raise ArmadaptError(f"{url} did not finish loading within {self.timeout:.0f} s")
        self.evaluate(READY)

    def evaluate(self, expression: str):
        """Value of a JavaScript expression in the page (promises are awaited)."""
        result = self.call("Runtime.evaluate", expression=expression, awaitPromise=True, returnByValue=True)
        if "exceptionDetails" in result:
            details = result["exceptionDetails"]
            text = details.get("exception", {}).get("description") or details.get("text")
            raise ArmadaptError(f"the page failed on {expression!r}: {text}")
        return result["result"].get("value")

    def settle(self, seconds: float) -> None:
        """Let ``seconds`` of page time pass, then two animation frames."""
        self.evaluate(SETTLE.format(ms=int(round(seconds * 1000))))

    def png(self) -> bytes:
        """The page as drawn now, as PNG bytes."""
        return base64.b64decode(self.call("Page.captureScreenshot", format="png")["data"])


def screenshot(html, png, *, size=(1200, 800), wait: float = 1.0, moment: float | None = None,
               timeout: float = 120.0) -> Path:
    """Load ``html`` and write a PNG of the page ``wait`` s after its replay has been
    fed to the viewer; with ``moment`` (s), the replay is first paused at that time of
    the run (``#t=``). The PNG is written atomically."""
    url = Path(html).resolve().as_uri() + ("" if moment is None else f"#t={float(moment):g}")
    with Chromium(size=size, timeout=timeout) as page:
        page.open(url)
        page.settle(wait)
        image = page.png()
    write_bytes_atomic(png, image, "screenshot")
    return Path(png)
