"""The ``vcan`` tier: tests that need a real SocketCAN ``vcan0``.

They run where the kernel has SocketCAN: inside the ``hil vcan`` VM or on a native
host. Elsewhere they are skipped with one line, except under ``CI=true``, where a
selected vcan test without a vcan0 is an error (no silently skipped tier). Host-side
unit tests of the runner in this folder are not marked and always run.
"""

from __future__ import annotations

import functools
import os
import threading
import time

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


def _preload() -> dict[str, float]:
    import hil.cli
    from hil.vcan.forked import preload

    return preload([*NODE_MODULES, *(f"hil.cli.{name}" for name in hil.cli.SUBCOMMANDS)])


class _Preloading(threading.Thread):
    """The preload, begun as soon as the session knows it needs it (a minute and more in the VM, while
    the smoke tests' fresh interpreters run); nothing forks before ``preloaded`` has joined it."""

    def __init__(self) -> None:
        super().__init__(name="vcan-preload", daemon=True)
        self.took: dict[str, float] = {}
        self.error: BaseException | None = None

    def run(self) -> None:
        try:
            self.took = _preload()
        except BaseException as exc:  # handed to the fixture, which raises it in the test that needs it
            self.error = exc


_PRELOADING: list[_Preloading] = []


def pytest_collection_finish(session: pytest.Session) -> None:
    if _vcan_ready() and any("preloaded" in getattr(item, "fixturenames", ()) for item in session.items):
        _PRELOADING.append(_Preloading())
        _PRELOADING[0].start()


@pytest.fixture(scope="session")
def preloaded() -> dict[str, float]:
    """The nodes' modules imported in this process once, the compiled kernels warmed (numba's cache,
    built on the host for the VM), so the tier forks its node processes from it (``hil.vcan.forked``)
    instead of starting a fresh interpreter for each: seconds each import took."""
    started = time.monotonic()
    if not _PRELOADING:  # a session that selected no test needing it at collection
        _PRELOADING.append(_Preloading())
        _PRELOADING[0].start()
    _PRELOADING[0].join()
    if _PRELOADING[0].error is not None:
        raise _PRELOADING[0].error
    took = _PRELOADING[0].took
    slowest = sorted(took.items(), key=lambda item: -item[1])[:3]
    print(
        f"\n[vcan tier] preloaded {len(took)} modules in {sum(took.values()):.1f} s, "
        f"{time.monotonic() - started:.1f} s of it waited for here (slowest: "
        + ", ".join(f"{name} {seconds:.1f} s" for name, seconds in slowest)
        + ")"
    )
    return took


@pytest.fixture
def vcan_channel() -> str:
    """The real SocketCAN interface of the tier (``"vcan0"``), up and bindable."""
    return VCAN_CHANNEL
