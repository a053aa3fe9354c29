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


#: What the tier's node processes (and its in-test offline sim) import; with the ``hil`` CLI's
#: subcommands (``hil.cli.main`` builds them all) they are loaded once, see ``preloaded``.
NODE_MODULES: tuple[str, ...] = (
    "hil.cli",
    "hil.control.design",
    "hil.control.registry",
    "hil.sim",
    "hil.wire.codec",
    "hil.wire.inprocess",
    "plant_emulator.cli",
    "plant_emulator.model",
    "plant_emulator.sensors",
    "can.interfaces.socketcan",
    "can.logger",
)


@pytest.fixture(scope="session")
def preloaded() -> dict[str, float]:
    """Import the nodes' modules in this process once and warm the compiled kernels (numba's cache,
    built on the host for the VM), so the tier forks its node processes from it
    (``hil.vcan.forked``) instead of starting a fresh interpreter for each: seconds each import took."""
    import hil.cli
    from hil.vcan.forked import preload

    modules = [*NODE_MODULES, *(f"hil.cli.{name}" for name in hil.cli.SUBCOMMANDS)]
    took = preload(modules)
    slowest = sorted(took.items(), key=lambda item: -item[1])[:3]
    print(f"\n[vcan tier] preloaded {len(modules)} modules in {sum(took.values()):.1f} s (slowest: "
          + ", ".join(f"{name} {seconds:.1f} s" for name, seconds in slowest) + ")")
    return took


@pytest.fixture
def vcan_channel() -> str:
    """The real SocketCAN interface of the tier (``"vcan0"``), up and bindable."""
    return VCAN_CHANNEL
