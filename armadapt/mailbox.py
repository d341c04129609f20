"""A latest-value mailbox in shared memory: one writer process, one reader process.

The replanning worker and the control loop exchange their requests and results here
instead of through a pipe, so that the control loop makes no system call to send or
to receive: :meth:`Mailbox.put` copies a message into the shared block,
:meth:`Mailbox.get` copies the newest one out if there is a new one. A message sent
while the last one is still unread replaces it (the newest wins), which is what a
replanner wants.

Layout of the block (little-endian)::

    [0:8)   sequence number (uint64): odd while the writer is writing, even when done
    [8:16)  payload length (uint64)
    [16:20) CRC-32 of the payload (uint32)
    [24:)   payload

The writer marks the sequence number odd, writes the payload, its length and CRC, and
only then the even sequence number, in a store of its own. A reader copies the header
and the payload and accepts them only if the sequence number was even and unchanged
across the copy and the CRC matches (a seqlock whose checksum also catches a torn read
on a CPU that reorders stores): a message is either read whole or not at all. (With
the whole header in one store, a reader once saw the first message's even sequence
number beside the empty block's zero length and zero CRC, which is the CRC of nothing,
and handed out an empty message.) Messages are pickled by the caller.
"""

from __future__ import annotations

import struct
import sys
import zlib
from multiprocessing import shared_memory

import numpy as np

from .errors import ArmadaptError

_HEADER = struct.Struct("<QQI")
WIDTH = 11  # a ring slot: index, time, wrist, elbow, shoulder
_PAYLOAD = 24


class Mailbox:
    """A shared-memory slot for messages of up to ``capacity`` bytes (module docstring).

    ``Mailbox.create(capacity)`` makes a new block (the owner unlinks it on
    :meth:`close`); ``Mailbox.attach(name)`` opens it in the other process.
    """

    def __init__(self, block: shared_memory.SharedMemory, owner: bool):
        self._block, self._owner = block, owner
        self._buf = block.buf
        self.capacity = block.size - _PAYLOAD
        self._seq = _HEADER.unpack_from(self._buf, 0)[0]  # the writer's count, the reader's last seen
        self._closed = False

    @classmethod
    def create(cls, capacity: int) -> Mailbox:
        block = shared_memory.SharedMemory(create=True, size=_PAYLOAD + int(capacity))
        block.buf[:_PAYLOAD] = bytes(_PAYLOAD)
        return cls(block, owner=True)

    @classmethod
    def attach(cls, name: str) -> Mailbox:
        if sys.version_info >= (3, 13):  # the creator owns the block: do not track it here
            return cls(shared_memory.SharedMemory(name=name, track=False), owner=False)
        return cls(shared_memory.SharedMemory(name=name), owner=False)  # spawn: the parent's tracker

    @property
    def name(self) -> str:
        return self._block.name

    def put(self, payload: bytes) -> None:
        """Publish ``payload`` (replaces an unread message)."""
        n = len(payload)
        if n > self.capacity:
            raise ArmadaptError(f"a message of {n} bytes does not fit the {self.capacity}-byte mailbox")
        seq = self._seq + 1  # odd: writing
        struct.pack_into("<Q", self._buf, 0, seq)
        self._buf[_PAYLOAD:_PAYLOAD + n] = payload
        struct.pack_into("<QI", self._buf, 8, n, zlib.crc32(payload))  # length and checksum, still odd
        self._seq = seq + 1
        struct.pack_into("<Q", self._buf, 0, self._seq)  # even, last: published

    def get(self) -> bytes | None:
        """The newest message if it is new since the last ``get``, else None."""
        seq, n, crc = _HEADER.unpack_from(self._buf, 0)
        if seq == self._seq or seq & 1 or n > self.capacity:
            return None
        payload = bytes(self._buf[_PAYLOAD:_PAYLOAD + n])
        if _HEADER.unpack_from(self._buf, 0) != (seq, n, crc) or zlib.crc32(payload) != crc:
            return None  # written while we read: the next get has it whole
        self._seq = seq
        return payload

    def close(self) -> None:
        """Release the block (the owner also removes it); idempotent."""
        if self._closed:
            return
        self._closed = True
        self._buf = None
        try:
            self._block.close()
        except BufferError:  # pragma: no cover - a memoryview still exported
            pass
        if self._owner:
            try:
                self._block.unlink()
            except FileNotFoundError:
                pass


class SampleRing:
    """Motion-capture frames ``(t, wrist, elbow, shoulder)`` in a shared ring of ``size``
    slots: one writer appends, one reader in another process takes everything new, in
    order.

    Slot ``k % size`` holds ``(k, t, wrist (3), elbow (3), shoulder (3))``: the reader
    accepts frame ``k`` only if its slot says ``k`` (written whole; a slot overwritten
    since, by a writer more than ``size`` frames ahead, is reported as lost). Element 0
    of the block counts the frames written. NaN coordinates (a lost marker) travel as
    they are; an elbow or shoulder that was not given (None) travels as +inf.
    """

    def __init__(self, block: shared_memory.SharedMemory, owner: bool):
        self._block, self._owner = block, owner
        self._data = np.ndarray((block.size // 8,), dtype=np.float64, buffer=block.buf)
        self.size = (len(self._data) - 1) // WIDTH
        self._slots = self._data[1:1 + WIDTH * self.size].reshape(self.size, WIDTH)
        self._next = 0  # writer: samples written; reader: the next sample it expects
        self._closed = False

    @classmethod
    def create(cls, size: int) -> SampleRing:
        block = shared_memory.SharedMemory(create=True, size=8 * (1 + WIDTH * int(size)))
        ring = cls(block, owner=True)
        ring._data[:] = -1.0
        ring._data[0] = 0.0
        return ring

    @classmethod
    def attach(cls, name: str) -> SampleRing:
        if sys.version_info >= (3, 13):
            return cls(shared_memory.SharedMemory(name=name, track=False), owner=False)
        return cls(shared_memory.SharedMemory(name=name), owner=False)

    @property
    def name(self) -> str:
        return self._block.name

    def append(self, t: float, p, elbow=None, shoulder=None) -> None:
        k = self._next
        slot = self._slots[k % self.size]
        slot[1] = t
        slot[2:5] = p
        slot[5:8] = np.inf if elbow is None else elbow
        slot[8:11] = np.inf if shoulder is None else shoulder
        slot[0] = k  # last: the slot is whole
        self._next = k + 1
        self._data[0] = k + 1

    @property
    def written(self) -> int:
        """Samples appended so far (the writer's count)."""
        return self._next

    def take(self, upto: int | None = None) -> tuple[np.ndarray, int]:
        """``(frames (n, 10) of t, wrist, elbow, shoulder in order; how many were lost)``:
        everything written since the last ``take`` (only frames before number ``upto``,
        if given)."""
        end = int(self._data[0]) if upto is None else min(int(self._data[0]), int(upto))
        if end <= self._next:
            return np.empty((0, WIDTH - 1)), 0
        lost = max(end - self._next - self.size, 0)
        start = self._next + lost
        index = np.arange(start, end)
        rows = self._slots[index % self.size].copy()
        whole = rows[:, 0] == index
        if not whole.all():  # overwritten while we read: the writer is a lap ahead
            lost += int(np.sum(~whole))
            rows = rows[whole]
        self._next = end
        return rows[:, 1:], lost

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._slots = self._data = None
        try:
            self._block.close()
        except BufferError:  # pragma: no cover
            pass
        if self._owner:
            try:
                self._block.unlink()
            except FileNotFoundError:
                pass
