"""What the adapter is doing: a word and its reasons, printable as one string.

:class:`Status` is a ``str`` (``"stopped; hand lost, speed and separation"``), so it
prints and compares as before, but control flow reads its fields instead of parsing
it: ``status.word`` is a :class:`Word` and ``status.reasons`` a set of :class:`Reason`
flags::

    if cmd.status.word is Word.STOPPED and Reason.HAND_LOST in cmd.status.reasons: ...
"""

from __future__ import annotations

import enum


class Word(str, enum.Enum):
    """The main state of the motion."""

    EXECUTING = "executing"  # moving along the plan at the nominal rate
    DEFORMED = "deformed"  # moving along a plan deformed around the person
    SLOWING = "slowing"  # moving, slower than nominal
    STOPPED = "stopped"  # at rest on the path, waiting
    RESUMING = "resuming"  # back up to speed after a stop
    HARD_STOP = "hard_stop"  # braking as hard as the joint limits allow
    DWELL = "dwell"  # at the end of a motion (a grasp or a release)
    DONE = "done"  # every motion finished

    def __str__(self) -> str:
        return self.value


class Reason(enum.Flag):
    """Why the adapter does what it does (any combination)."""

    NONE = 0
    HAND_LOST = enum.auto()  # no marker for longer than the timeout: come to rest
    SPEED_SEPARATION = enum.auto()  # the ISO/TS 15066 monitor caps the speed
    NO_SAFE_DEFORMATION = enum.auto()  # a replan of the last 0.5 s found no safe plan (infeasible, out of time)
    MAKING_ROOM = enum.auto()  # going on, because stopping here would block the person
    WAITED = enum.auto()  # stood long enough for a hand that does not come: going on
    WORKER_LATE = enum.auto()  # the replanner did not answer in time: come to rest
    WORKER_FAILED = enum.auto()  # the replanner raised or died: come to rest
    LIMITED = enum.auto()  # a command had to be corrected to stay inside the joint limits
    OBSTACLE = enum.auto()  # a static obstacle is in the way of the plan: stopped before it


_REASON_TEXT = {
    Reason.HAND_LOST: "hand lost",
    Reason.SPEED_SEPARATION: "speed and separation",
    Reason.NO_SAFE_DEFORMATION: "no safe deformation",
    Reason.MAKING_ROOM: "making room",
    Reason.WAITED: "waited, going on",
    Reason.WORKER_LATE: "replanner late",
    Reason.WORKER_FAILED: "replanner failed",
    Reason.LIMITED: "command limited",
    Reason.OBSTACLE: "obstacle in the way",
}


_CACHE: dict = {}


class Status(str):
    """``word`` and ``reasons``, as the string ``"word; reason, reason"``."""

    word: Word
    reasons: Reason

    def __new__(cls, word: Word, reasons: Reason = Reason.NONE) -> Status:
        key = (word, reasons)
        cached = _CACHE.get(key)
        if cached is not None:  # a control loop makes the same few statuses over and over
            return cached
        word = Word(word)
        text = word.value
        parts = [_REASON_TEXT[r] for r in _REASON_TEXT if r in reasons]
        if parts:
            text += "; " + ", ".join(parts)
        obj = super().__new__(cls, text)
        obj.word, obj.reasons = word, Reason(reasons)
        if len(_CACHE) < 1024:
            _CACHE[key] = obj
        return obj

    def __reduce__(self):
        return Status, (self.word, self.reasons)
