"""One POSIX shared-memory segment carved into named, 64-byte-aligned numpy arrays.

The real-time process creates the segment (:meth:`SharedArrays.create`, a
``multiprocessing.shared_memory.SharedMemory``, so its ``resource_tracker`` knows it); the
publisher process maps it by name (:meth:`SharedArrays.attach`, done when a
:class:`~hil.telemetry.buffer.TickBuffer` or :class:`~hil.telemetry.events.EventQueue`
is unpickled there) without registering it anywhere. Only the creator removes the name:
explicitly (``unlink``, as :meth:`TelemetryPublisher.close` does), when its object is
garbage collected, or at interpreter exit. If the creator is killed, its resource
tracker removes the name; the publisher's mapping stays valid until it exits.

Ordering: the producer writes a slot, then stores the new write index (an aligned 8-byte
store, atomic on x86-64 and aarch64). The consumer loads the index, copies the slots,
then loads the index again. This relies on stores becoming visible in program order
(x86-64 TSO); CPython offers no memory fences.

This module does not import Rerun.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import secrets
import weakref
from collections.abc import Mapping
from dataclasses import dataclass
from multiprocessing import shared_memory
from typing import Any

import numpy as np
import numpy.typing as npt

_ALIGN = 64  # one cache line: producer-owned and consumer-owned words never share one


@dataclass(frozen=True)
class ArraySpec:
    """Layout of one array in the segment.

    Attributes
    ----------
    dtype : str
        numpy dtype string, e.g. ``"<f8"``.
    shape : tuple of int
    offset : int
        Byte offset in the segment (multiple of 64).
    """

    dtype: str
    shape: tuple[int, ...]
    offset: int


def _layout(arrays: Mapping[str, tuple[str, tuple[int, ...]]]) -> tuple[dict[str, ArraySpec], int]:
    specs: dict[str, ArraySpec] = {}
    offset = 0
    for name, (dtype, shape) in arrays.items():
        specs[name] = ArraySpec(dtype, shape, offset)
        nbytes = int(np.dtype(dtype).itemsize * int(np.prod(shape, dtype=np.int64)))
        offset += -(-nbytes // _ALIGN) * _ALIGN
    return specs, max(offset, _ALIGN)


class _Segment(shared_memory.SharedMemory):
    """A SharedMemory that does not complain when numpy views outlive it (they keep the mapping)."""

    def __del__(self) -> None:
        with contextlib.suppress(OSError, BufferError):
            self.close()


def _unlink_name(segment: shared_memory.SharedMemory) -> None:
    """Remove the name; tolerant of the other side having removed it already."""
    with contextlib.suppress(FileNotFoundError):
        segment.unlink()


class SharedArrays:
    """Named numpy views into one shared-memory segment.

    Use :meth:`create` or :meth:`attach`, not the constructor.

    Attributes
    ----------
    name : str
        Segment name (``/dev/shm/<name>`` on Linux while linked).
    specs : dict of str to ArraySpec
        The layout, identical on both sides.
    arrays : dict of str to ndarray
        The views.
    owner : bool
        True in the creating process.
    """

    def __init__(
        self, name: str, buf: memoryview, specs: dict[str, ArraySpec], segment: shared_memory.SharedMemory | None
    ) -> None:
        self._segment = segment
        self.name = name
        self.specs = specs
        self.owner = segment is not None
        self.buffer: memoryview = buf
        self.arrays: dict[str, npt.NDArray[np.generic]] = {
            name: np.ndarray(spec.shape, dtype=np.dtype(spec.dtype), buffer=buf, offset=spec.offset)
            for name, spec in specs.items()
        }
        self._unlinked = False
        # The creator removes the name when this object goes away or the interpreter exits.
        self._finalizer = weakref.finalize(self, _unlink_name, segment) if segment is not None else None

    @classmethod
    def create(cls, prefix: str, arrays: Mapping[str, tuple[str, tuple[int, ...]]]) -> SharedArrays:
        """Create a zero-filled segment holding ``arrays`` (name -> (dtype, shape))."""
        specs, size = _layout(arrays)
        name = f"{prefix}_{secrets.token_hex(6)}"
        segment = _Segment(name=name, create=True, size=size)
        # The mapping holds the memory; the descriptor is not needed once mapped. Left open it would keep
        # an unlinked segment's memory after the last view is gone: numpy views make SharedMemory.close()
        # fail with BufferError before it closes the descriptor, so it never did (a test session held
        # hundreds of such segments, 18 GB).
        fd: int = getattr(segment, "_fd", -1)  # CPython's POSIX SharedMemory keeps it as ``_fd``
        if fd >= 0:
            os.close(fd)
            setattr(segment, "_fd", -1)  # noqa: B010 (a private attribute typeshed does not declare)
        buf = segment.buf
        assert buf is not None
        # Touch every page now, so the tick never takes a first-touch page fault in the ring.
        np.frombuffer(buf, dtype=np.uint8)[:] = 0
        return cls(segment.name, buf, specs, segment)

    @classmethod
    def attach(cls, name: str, specs: dict[str, ArraySpec]) -> SharedArrays:
        """Map an existing segment (in the consumer process), without registering it with a resource tracker.

        ``SharedMemory(name)`` would register it with this process's tracker (Python 3.11),
        which would then unlink the creator's segment when this process exits.

        Raises
        ------
        FileNotFoundError
            If no segment of that name exists (already unlinked, or the creator is gone).
        """
        import _posixshmem

        fd = _posixshmem.shm_open("/" + name, os.O_RDWR, mode=0o600)
        try:
            mapping = mmap.mmap(fd, os.fstat(fd).st_size)
        finally:
            os.close(fd)
        return cls(name, memoryview(mapping), specs, None)

    def memoryview_of(self, name: str, fmt: str) -> Any:
        """A flat memoryview of array ``name`` with struct format ``fmt`` (cheaper stores than numpy).

        Typed ``Any``: typeshed's ``memoryview`` accepts only ints in item assignment.
        """
        spec = self.specs[name]
        nbytes = int(np.dtype(spec.dtype).itemsize * int(np.prod(spec.shape, dtype=np.int64)))
        flat: Any = self.buffer[spec.offset : spec.offset + nbytes]
        return flat.cast(fmt)

    def unlink(self) -> None:
        """Remove the segment's name (creator only; a no-op on the attached side); mappings stay valid. Idempotent."""
        if self._unlinked or self._segment is None:
            return
        self._unlinked = True
        if self._finalizer is not None:
            self._finalizer.detach()
        _unlink_name(self._segment)
