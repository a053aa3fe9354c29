"""Compiled kernels: one decorator, numba's on-disk cache, compilation before any clock starts.

A kernel is a plain Python function over numpy arrays and floats, compiled by numba
(``nopython`` mode). Each kernel keeps a readable numpy reference implementation that the
tests hold it to; the kernel is the fast copy, never the specification.

Why numba: the tick's work is small dense algebra and scalar branches on three channels,
which numba compiles from the same Python text (no second language, no build step), and
its on-disk cache makes a warm start a load instead of a compile.

Cache and portability
---------------------
* ``cache=True``: compiled code is stored beside the source (``__pycache__``) or, when that
  is not writable, in numba's user cache; ``NUMBA_CACHE_DIR`` chooses the folder (the VM,
  whose root filesystem is read-only, points it into its read-write folder).
* The cache is keyed by the CPU model. ``NUMBA_CPU_NAME=generic`` (which also drops CPU
  features) builds code that any x86-64 runs, for a cache made on one machine and loaded on
  another (the VM's emulated CPU differs from the host's).
* ``NUMBA_DISABLE_JIT=1`` runs every kernel as plain Python (for debugging).

Warm-up
-------
A node must never compile inside its first tick: :func:`warm_up` calls every registered
warm-up hook (each calls its kernels once on representative arguments), and the nodes call
it before their clock starts. A hook is registered with :func:`register_warm_up` by the
module that defines the kernels, so ``warm_up()`` warms exactly the kernels imported so far.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any, TypeVar

import numba

F = TypeVar("F", bound=Callable[..., Any])

_WARM_UPS: dict[str, Callable[[], None]] = {}


def kernel(fn: F) -> F:
    """Compile ``fn`` with numba: nopython, cached on disk, GIL released, numpy's float semantics.

    ``error_model="numpy"``: a division by zero gives inf/NaN as numpy would, with no exception
    check in the loop. No ``fastmath``: the kernels must agree with their references.
    """
    compiled: F = numba.njit(cache=True, nogil=True, error_model="numpy")(fn)  # type: ignore[assignment]
    return compiled


def register_warm_up(name: str) -> Callable[[Callable[[], None]], Callable[[], None]]:
    """Register ``fn`` (no arguments) as the warm-up of the kernels of ``name`` (a module name)."""

    def register(fn: Callable[[], None]) -> Callable[[], None]:
        _WARM_UPS[name] = fn
        return fn

    return register


def warm_up() -> dict[str, float]:
    """Compile (or load from the cache) every kernel imported so far.

    Returns
    -------
    dict
        Seconds each registered hook took, by name, in registration order.
    """
    took: dict[str, float] = {}
    for name, fn in list(_WARM_UPS.items()):
        started = time.perf_counter()
        fn()
        took[name] = time.perf_counter() - started
    return took


def registered() -> tuple[str, ...]:
    """Names of the registered warm-up hooks."""
    return tuple(_WARM_UPS)
