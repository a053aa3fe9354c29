"""Typed access to what numba adds to a compiled kernel.

:func:`hil.jit.kernel` keeps the Python signature of the function it compiles (so callers are
checked against it); the tests that look at the compiled side (its signatures, its interpreted
``py_func``) take the numba dispatcher through :func:`dispatcher`.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from numba.core.dispatcher import Dispatcher


def dispatcher(kernel: Callable[..., Any]) -> Dispatcher:
    """The numba dispatcher behind ``kernel`` (an assertion error when it is not compiled)."""
    assert isinstance(kernel, Dispatcher), f"{kernel!r} is not a numba dispatcher (NUMBA_DISABLE_JIT set?)"
    return kernel
