"""Where replans run: in a watched worker process (real time) or inline (simulation).

A Python thread does not take replanning off the control loop: it shares the GIL, and
a replan holds it for milliseconds at a time. :class:`ProcessWorker` runs a
:class:`~armadapt.replan.Replanner` in its own process (started with "spawn", so it
inherits no threads or locks). Requests and results go through two shared-memory
mailboxes (:class:`~armadapt.mailbox.Mailbox`), so the control loop makes no system
call to hand off a request or to pick up a result: it publishes an immutable
:class:`~armadapt.replan.ReplanRequest` snapshot (a few kB) and looks for the answer
without waiting; the newest request wins when the worker falls behind. A pipe carries
only the start-up handshake, stop and the test hook. The worker is watched: :meth:`health`
says whether it is alive, whether its last answer was an error,
and whether an answer is late. :meth:`close` stops it (politely, then by force), is
idempotent, and leaves no process behind.

:class:`InlineWorker` has the same interface and runs each request at once, in the
caller: what simulations and tests use, deterministic by construction.
"""

from __future__ import annotations

import dataclasses
import logging
import multiprocessing as mp
import os
import pickle
import time
import traceback
from dataclasses import dataclass

import numpy as np

from .errors import ArmadaptError, InputError
from .mailbox import Mailbox, SampleRing
from .wire import decode_reply, decode_request, encode_error, encode_request, encode_result

log = logging.getLogger(__name__)

START_TIMEOUT = 120.0  # s for a worker to build its robot and deformers
POLL_INTERVAL = 2e-4  # s between the worker's looks at its request mailbox
REQUEST_CAPACITY = 1 << 20  # bytes: a request is a few kB (more with many learned goals)
SAMPLE_RING = 1 << 14  # marker samples the worker may fall behind (164 s at 100 Hz)
REPLY_CAPACITY = 1 << 20  # bytes: weights, a rate schedule, an error message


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

    def poll(self) -> None:
        return None

    def take(self, request_id: int, block: bool = False, timeout: float = 0.0):
        return self._results.pop(request_id, None)

    def health(self, now: float = 0.0, late_after: float = float("inf")) -> Health:
        return Health(True, self._failed, False)

    def close(self) -> None:
        self._results.clear()


class ProcessWorker:
    """A :class:`~armadapt.replan.Replanner` in its own process (module docstring).

    ``result_capacity``: bytes a pickled forecast may take in its shared-memory mailbox.
    """

    def __init__(self, replanner_args: dict, start_timeout: float = START_TIMEOUT,
                 result_capacity: int = 1 << 22, predictor=None, cpus: frozenset[int] | None = None):
        ctx = mp.get_context("spawn")
        self._closed = True  # until everything below exists
        self._samples = SampleRing.create(SAMPLE_RING) if predictor is not None else None
        self._requests = Mailbox.create(REQUEST_CAPACITY)
        self._replies = Mailbox.create(REPLY_CAPACITY)
        self._forecasts = Mailbox.create(int(result_capacity))
        self._prediction = None
        try:
            self._conn, child = ctx.Pipe(duplex=True)
            boxes = (self._requests.name, self._replies.name, self._forecasts.name,
                     None if self._samples is None else self._samples.name)
            # the process object is kept small (it goes through a pipe that a child which
            # dies before reading it all would leave the parent blocked on: a script that
            # forgot its ``__main__`` guard); the replanner's arguments follow on the
            # connection, which fails instead
            self.process = ctx.Process(target=_serve, args=(child, boxes, cpus), name="armadapt-replan", daemon=True)
            self.process.start()
        except BaseException:
            self._close_boxes()
            raise
        child.close()
        self._closed = False
        try:
            self._conn.send((replanner_args, predictor))
        except (BrokenPipeError, ConnectionError, OSError):
            pass  # the child is gone: said below, with its exit code
        self._results: dict[int, object] = {}
        self._failed: str | None = None
        self._waiting_since: float | None = None  # when the oldest unanswered request was sent
        self._last_id = -1
        deadline = time.perf_counter() + start_timeout
        while not self._conn.poll(0.05):
            if not self.process.is_alive():
                self._exited_while_starting()
            if time.perf_counter() > deadline:
                self.close()
                raise ArmadaptError(f"the replanning worker did not start within {start_timeout:.0f} s")
        kind, payload = self._recv()
        if kind == "dead":  # the connection closed: the process is on its way out
            self.process.join(5.0)
            self._exited_while_starting()
        if kind != "ready":
            self.close()
            raise ArmadaptError(f"the replanning worker could not start: {payload}")

    def _exited_while_starting(self) -> None:
        code = self.process.exitcode
        self.close()
        raise ArmadaptError(
            f"the replanning worker process exited while starting (code {code}); a script that makes a "
            "threaded Adapter must do so under 'if __name__ == \"__main__\":' (the worker is started "
            "with 'spawn' and imports the script again)")

    def _recv(self):
        try:
            return self._conn.recv()
        except (EOFError, OSError) as exc:
            return "dead", f"{type(exc).__name__}"

    def observe(self, t: float, p, elbow=None, shoulder=None) -> None:
        """Pass a motion-capture frame on to the worker's predictor (a few stores, no
        system call)."""
        if not self._closed and self._samples is not None:
            self._samples.append(t, p, elbow, shoulder)

    @property
    def observed(self) -> int:
        """Marker samples passed on so far (a request's forecast is made from these)."""
        return -1 if self._samples is None else self._samples.written

    def learned_predictor(self, timeout: float = 5.0):
        """The worker's predictor, with all it has learned (None if the worker cannot say)."""
        if self._samples is None:
            return None
        payload = self._query("predictor", timeout)
        return None if payload is None else pickle.loads(payload)

    def _query(self, kind: str, timeout: float):
        """Ask the worker a question of ``kind`` on the pipe; its answer's payload, or None
        if the worker is closed, gone, or silent for ``timeout`` s."""
        if self._closed or not self.process.is_alive():
            return None
        try:
            self._conn.send((kind, None))
            if not self._conn.poll(timeout):
                return None
            answer, payload = self._recv()
        except (BrokenPipeError, OSError):
            return None
        return payload if answer == kind else None

    def submit(self, request, now: float = 0.0) -> None:
        """Publish ``request`` in the request mailbox (no system call; replaces a request
        the worker has not picked up yet)."""
        if self._closed:
            return
        self._requests.put(encode_request(request))
        if self._waiting_since is None:
            self._waiting_since = now

    def _drain(self) -> None:
        """Take the newest answer from the reply mailbox, if a new one has come."""
        if self._closed:
            return
        payload = self._replies.get()
        if payload is None:
            return
        kind, answer = decode_reply(payload)
        self._results = {answer.request_id: answer}  # the newest wins: older answers are moot
        self._failed = answer.message if kind == "error" else None
        self._waiting_since = None

    def latest_prediction(self):
        """The forecast of the newest answer (None before the first): results come without
        theirs, which has a mailbox of its own that only this call reads (off the cycle)."""
        if not self._closed:
            payload = self._forecasts.get()
            if payload is not None:
                self._prediction = pickle.loads(payload)
        return self._prediction

    def poll(self) -> None:
        """Pick up an answer that has come (a look at the mailbox's header when none has):
        a control loop calls this every cycle, so that decoding an answer happens in the
        cycle it arrives, not in the cycle that takes it over."""
        self._drain()

    def take(self, request_id: int, block: bool = False, timeout: float = 0.0):
        """The result (or :class:`Failure`) of ``request_id`` if it has come; with ``block``,
        waiting at most ``timeout`` s for it (never forever). Its ``prediction`` is None:
        see :meth:`latest_prediction`."""
        self._drain()
        if block and request_id not in self._results and not self._closed:
            deadline = time.perf_counter() + timeout
            while request_id not in self._results and self.process.is_alive() and time.perf_counter() < deadline:
                time.sleep(POLL_INTERVAL)
                self._drain()
        return self._results.pop(request_id, None)

    def health(self, now: float, late_after: float) -> Health:
        """Alive, failed, late. Whether the process lives is asked of the system (a
        ``waitpid``) only while an answer is outstanding: a worker that has answered every
        request is alive, and one that died since leaves its next request unanswered."""
        waiting = self._waiting_since is not None
        alive = not self._closed and (not waiting or self.process.is_alive())
        late = waiting and now - self._waiting_since > late_after
        return Health(alive, self._failed, late)

    def kernels_compiled_since_start(self, timeout: float = 5.0) -> list[str] | None:
        """The compiled kernels that the worker specialised (compiled, or loaded from the
        cache) after its warm-up: what made a replan wait for the compiler. Empty when the
        warm-up covered everything; None if the worker cannot say. A diagnostic (it walks
        the worker's heap), not for the control cycle."""
        payload = self._query("kernels", timeout)
        return None if payload is None else list(payload)

    def inject(self, fault: str) -> None:
        """Test hook: make the worker ``"raise"`` on every request from now on, or ``"hang"``
        or ``"die"`` on the next one; ``None`` clears a fault."""
        self._conn.send(("fault", fault))
        if not self._conn.poll(START_TIMEOUT):  # applied before the next request is read
            raise ArmadaptError("the replanning worker did not acknowledge the injected fault")
        self._recv()

    def close(self) -> None:
        """Stop the worker process (idempotent; never leaves it or its shared memory behind)."""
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
        self._close_boxes()

    def _close_boxes(self) -> None:
        for box in (self._requests, self._replies, self._forecasts, self._samples):
            if box is not None:
                box.close()

    def __del__(self):  # a worker nobody closed still goes away with its adapter
        try:
            self.close()
        except Exception:  # pragma: no cover - interpreter shutdown
            pass


def _serve(conn, boxes: tuple, cpus=None) -> None:  # pragma: no cover
    """The worker process: receive the replanner's arguments and the predictor (the first
    message), build the replanner, then answer the newest request, polling
    the request mailbox every ``POLL_INTERVAL`` s and the pipe for stop, the learned
    predictor and test faults. With a ``predictor`` it learns from the samples in the
    ring and makes the forecast snapshot of each request that comes without one. With
    ``cpus`` it runs on those CPUs only (away from the control thread's)."""
    from .replan import Replanner

    try:
        replanner_args, predictor = conn.recv()
    except (EOFError, OSError):
        return  # the control process went away before it said what to build
    try:
        if cpus:
            os.sched_setaffinity(0, cpus)
        requests, replies, forecasts = (Mailbox.attach(name) for name in boxes[:3])
        samples = SampleRing.attach(boxes[3]) if boxes[3] is not None else None
        replanner = Replanner(**replanner_args)
        replanner.warm_up()  # the first request should not wait for the compiled kernels
        warmed = kernel_specialisations()
    except Exception as exc:
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    conn.send(("ready", os.getpid()))
    fault = None
    try:
        while True:
            try:
                while conn.poll():
                    kind, payload = conn.recv()
                    if kind == "stop":
                        return
                    if kind == "kernels":
                        conn.send(("kernels", grown_kernels(warmed)))
                        continue
                    if kind == "predictor":
                        _learn(predictor, samples)  # everything sent before the question
                        conn.send(("predictor", pickle.dumps(predictor, protocol=pickle.HIGHEST_PROTOCOL)))
                        continue
                    fault = payload
                    conn.send(("ok", None))
            except (EOFError, OSError):
                return  # the control process is gone
            message = requests.get()
            if message is None:
                time.sleep(POLL_INTERVAL)
                continue
            request = decode_request(message)
            if fault == "die":
                os._exit(3)
            if fault == "hang":
                time.sleep(3600.0)
            try:
                if fault == "raise":  # from now on, every request
                    raise RuntimeError("injected fault")
                if request.forecast is None:  # from exactly the samples the control loop had then
                    _learn(predictor, samples, request.observed)
                    request = dataclasses.replace(request, forecast=predictor.forecast_state())
                result = replanner.run(request)
                forecasts.put(pickle.dumps(result.prediction, protocol=pickle.HIGHEST_PROTOCOL))
                replies.put(encode_result(result))  # the control loop's share: no forecast
            except Exception as exc:
                failure = Failure(request.id, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=3)}")
                replies.put(encode_error(failure))
    finally:
        for box in (requests, replies, forecasts, samples):
            if box is not None:
                box.close()


def _learn(predictor, samples: SampleRing, upto: int | None = None) -> None:  # pragma: no cover - worker
    """Feed the predictor the samples that came since the last look (before ``upto``)."""
    rows, lost = samples.take(upto)
    if lost:
        log.warning("the replanning worker fell %d marker samples behind; they were not learned from", lost)
    for row in rows:
        if row[0] > predictor.last_time:
            elbow, shoulder = row[4:7], row[7:10]
            predictor.observe(row[0], row[1:4], elbow=None if np.isposinf(elbow[0]) else elbow,
                              shoulder=None if np.isposinf(shoulder[0]) else shoulder)


def kernel_specialisations() -> dict:
    """Every numba dispatcher in this process and how many specialisations it has (a
    read-only or strided array is another type to numba: one more specialisation)."""
    import gc

    from numba.core.registry import CPUDispatcher

    return {k: len(k.overloads) for k in gc.get_objects() if isinstance(k, CPUDispatcher)}


def grown_kernels(before: dict) -> list[str]:
    """The qualified names of the dispatchers specialised since ``before`` (new ones too)."""
    return sorted(k.py_func.__qualname__ for k, n in kernel_specialisations().items() if n > before.get(k, 0))


def pin_to_cpus(cpus) -> frozenset[int]:
    """Run the calling thread on ``cpus`` only (Linux ``sched_setaffinity``); returns them.
    A control thread pinned to its own core, with the replanning worker on the others
    (``Adapter(..., worker_cpus=...)``), is not preempted by the replans nor has its
    caches evicted by them (see BENCHMARKS.md)."""
    wanted = checked_cpus(cpus, "cpus")
    try:
        os.sched_setaffinity(0, wanted)
    except OSError as exc:
        raise InputError(f"cpus {sorted(wanted)}: this process may not run there ({exc.strerror})") from None
    return wanted


def checked_cpus(cpus, name: str) -> frozenset[int]:
    """``cpus`` as a set of this machine's CPU numbers, or an InputError naming ``name``."""
    if not hasattr(os, "sched_setaffinity"):
        raise InputError(f"{name}: pinning to CPUs needs Linux (os.sched_setaffinity)")
    try:
        wanted = frozenset(int(c) for c in cpus)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a set of CPU numbers, got {cpus!r}") from None
    machine = range(os.cpu_count() or 1)
    if not wanted or not all(c in machine for c in wanted):
        raise InputError(f"{name} must be a non-empty set of this machine's CPUs 0-{len(machine) - 1}, "
                         f"got {sorted(wanted)}")
    return wanted
