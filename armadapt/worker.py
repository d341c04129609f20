"""Where replans run: in a watched worker process (real time) or inline (simulation).

A Python thread does not take replanning off the control loop: it shares the GIL, and
a replan holds it for milliseconds at a time. :class:`ProcessWorker` runs a
:class:`~armadapt.replan.Replanner` in its own process (started with "spawn", so it
inherits no threads or locks), fed through a pipe: the control loop sends immutable
:class:`~armadapt.replan.ReplanRequest` snapshots (a few kB) and polls for results
without waiting; the newest request wins when the worker falls behind. The worker is
watched: :meth:`health` says whether it is alive, whether its last answer was an error,
and whether an answer is late. :meth:`close` stops it (politely, then by force), is
idempotent, and leaves no process behind.

:class:`InlineWorker` has the same interface and runs each request at once, in the
caller: what simulations and tests use, deterministic by construction.
"""

from __future__ import annotations

import logging
import multiprocessing as mp
import os
import time
import traceback
from dataclasses import dataclass

from .errors import ArmadaptError

log = logging.getLogger(__name__)

START_TIMEOUT = 120.0  # s for a worker to build its robot and deformers


@dataclass(frozen=True)
class Failure:
    """A request the worker could not plan: which, and why."""

    request_id: int
    message: str


@dataclass(frozen=True)
class Health:
    alive: bool
    failed: str | None  # the last request's error, if it failed
    late: bool  # the answer to the last request is overdue


class InlineWorker:
    """Runs every request at once, in the caller (same interface as :class:`ProcessWorker`)."""

    def __init__(self, make_replanner):
        self.replanner = make_replanner()
        self._results: dict[int, object] = {}
        self._failed: str | None = None

    def submit(self, request, now: float = 0.0) -> None:
        try:
            self._results = {request.id: self.replanner.run(request)}
            self._failed = None
        except Exception as exc:  # a bug or a bad input in the replan: report it, keep the loop alive
            log.exception("replan %d failed", request.id)
            self._results = {request.id: Failure(request.id, f"{type(exc).__name__}: {exc}")}
            self._failed = f"{type(exc).__name__}: {exc}"

    def take(self, request_id: int, block: bool = False, timeout: float = 0.0):
        return self._results.pop(request_id, None)

    def health(self, now: float = 0.0, late_after: float = float("inf")) -> Health:
        return Health(True, self._failed, False)

    def close(self) -> None:
        self._results.clear()


class ProcessWorker:
    """A :class:`~armadapt.replan.Replanner` in its own process (module docstring)."""

    def __init__(self, replanner_args: dict, start_timeout: float = START_TIMEOUT):
        ctx = mp.get_context("spawn")
        self._conn, child = ctx.Pipe(duplex=True)
        self.process = ctx.Process(target=_serve, args=(child, replanner_args), name="armadapt-replan", daemon=True)
        self.process.start()
        child.close()
        self._results: dict[int, object] = {}
        self._failed: str | None = None
        self._waiting_since: float | None = None  # when the oldest unanswered request was sent
        self._closed = False
        deadline = time.perf_counter() + start_timeout
        while not self._conn.poll(0.05):
            if not self.process.is_alive():
                code = self.process.exitcode
                self.close()
                raise ArmadaptError(
                    f"the replanning worker process exited while starting (code {code}); a script that makes a "
                    "threaded Adapter must do so under 'if __name__ == \"__main__\":' (the worker is started "
                    "with 'spawn' and imports the script again)")
            if time.perf_counter() > deadline:
                self.close()
                raise ArmadaptError(f"the replanning worker did not start within {start_timeout:.0f} s")
        kind, payload = self._recv()
        if kind != "ready":
            self.close()
            raise ArmadaptError(f"the replanning worker could not start: {payload}")

    def _recv(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            return "dead", f"{type(exc).__name__}"

    def submit(self, request, now: float = 0.0) -> None:
        """Send ``request`` (never blocks for long: the pipe takes a few kB at once)."""
        if self._closed:
            return
        try:
            self._conn.send(("plan", request))
            if self._waiting_since is None:
                self._waiting_since = now
        except (BrokenPipeError, OSError):
            self._failed = "the worker is gone"

    def _drain(self) -> None:
        while not self._closed and self._conn.poll():
            kind, payload = self._recv()
            if kind == "result":
                self._results[payload.request_id] = payload
                self._failed = None
                self._waiting_since = None  # answered (the newest request wins: older ones are moot)
            elif kind == "error":
                self._results[payload.request_id] = payload
                self._failed = payload.message
                self._waiting_since = None
            else:  # the pipe broke: the process is gone
                self._failed = f"the worker is gone ({payload})"
                break
        if len(self._results) > 8:  # answers nobody took (late ones): keep the newest few
            for key in sorted(self._results)[:-8]:
                del self._results[key]

    def take(self, request_id: int, block: bool = False, timeout: float = 0.0):
        """The result (or :class:`Failure`) of ``request_id`` if it has come; with ``block``,
        waiting at most ``timeout`` s for it (never forever)."""
        self._drain()
        if block and request_id not in self._results and not self._closed:
            deadline = time.perf_counter() + timeout
            while request_id not in self._results and self.process.is_alive():
                left = deadline - time.perf_counter()
                if left <= 0 or not self._conn.poll(min(left, 0.05)):
                    if left <= 0:
                        break
                    continue
                self._drain()
        return self._results.pop(request_id, None)

    def health(self, now: float, late_after: float) -> Health:
        self._drain()
        alive = not self._closed and self.process.is_alive()
        late = self._waiting_since is not None and now - self._waiting_since > late_after
        return Health(alive, self._failed, late)

    def inject(self, fault: str) -> None:
        """Test hook: make the worker ``"raise"`` on every request from now on, or ``"hang"``
        or ``"die"`` on the next one; ``None`` clears a fault."""
        self._conn.send(("fault", fault))

    def close(self) -> None:
        """Stop the worker process (idempotent; never leaves it running)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._conn.send(("stop", None))
        except (BrokenPipeError, OSError):
            pass
        self.process.join(timeout=2.0)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=2.0)
        if self.process.is_alive():
            self.process.kill()
            self.process.join(timeout=2.0)
        self._conn.close()

    def __del__(self):  # a worker nobody closed still goes away with its adapter
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


def _serve(conn, replanner_args: dict) -> None:  # pragma: no cover - runs in the worker process
    """The worker process: build the replanner, then answer requests (newest first)."""
    from .replan import Replanner

    try:
        replanner = Replanner(**replanner_args)
    except Exception as exc:
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", os.getpid()))
    fault = None
    while True:
        try:
            kind, payload = conn.recv()
            while kind == "plan" and conn.poll():  # fallen behind: the newest request wins
                newer = conn.recv()
                if newer[0] != "plan":
                    kind, payload = newer
                    break
                payload = newer[1]
        except (EOFError, OSError):
            return
        if kind == "stop":
            return
        if kind == "fault":
            fault = payload
            continue
        if fault == "die":
            os._exit(3)
        if fault == "hang":
            time.sleep(3600.0)
        try:
            if fault == "raise":  # from now on, every request
                raise RuntimeError("injected fault")
            conn.send(("result", replanner.run(payload)))
        except Exception as exc:
            conn.send(("error", Failure(payload.id, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}")))
