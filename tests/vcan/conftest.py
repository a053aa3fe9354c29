"""The ``vcan`` tier: tests that need a real SocketCAN ``vcan0``.

They run where the kernel has SocketCAN: inside the ``hil vcan`` VM or on a native
host. Elsewhere they are skipped with one line, except under ``CI=true``, where a
selected vcan test without a vcan0 is an error (no silently skipped tier). Host-side
unit tests of the runner in this folder are not marked and always run.
"""

from __future__ import annotations

import functools
import os

import pytest

from hil.vcan import native_vcan_available

#: The interface the tier uses.
VCAN_CHANNEL = "vcan0"

_RUN_HINT = ".venv/bin/python -m hil.vcan run -- .venv/bin/python -m pytest -p no:cacheprovider -m vcan tests/vcan"


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in {"true", "1", "yes"}


@functools.cache
def _vcan_ready() -> bool:
    return native_vcan_available(VCAN_CHANNEL)


def _where() -> str:
    guest = " in the hil vcan VM" if os.environ.get("HIL_VCAN_GUEST") == "1" else ""
    return f"kernel {os.uname().release}{guest}"


def pytest_report_header(config: pytest.Config) -> str:
    state = "up" if _vcan_ready() else "not available"
    return f"vcan tier: {VCAN_CHANNEL} {state} ({_where()})"


def pytest_runtest_setup(item: pytest.Item) -> None:
    if item.get_closest_marker("vcan") is None or _vcan_ready():
        return
    reason = f"no SocketCAN {VCAN_CHANNEL} on this host ({_where()}); run the tier with: {_RUN_HINT}"
    if _in_ci():
        pytest.fail(f"CI=true and a vcan test was selected, but {reason}", pytrace=False)
    pytest.skip(reason)


@pytest.fixture
def vcan_channel() -> str:
    """The real SocketCAN interface of the tier (``"vcan0"``), up and bindable."""
    return VCAN_CHANNEL
