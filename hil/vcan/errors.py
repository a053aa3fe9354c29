"""Typed errors of the vcan runner (stdlib only)."""

from __future__ import annotations

from pathlib import Path


class VcanUnavailableError(RuntimeError):
    """No path can give this host a real, up SocketCAN ``vcan0``.

    The message says what was tried and how to fix it, on one line, so the CLI can
    print it without a traceback.
    """


class VcanSetupError(RuntimeError):
    """``hil vcan setup`` could not install what the VM path needs.

    The message names the step that failed, the command and how to fix it.
    """


class VcanRunTimeoutError(TimeoutError):
    """The command (or the VM running it) did not finish within the timeout.

    Attributes
    ----------
    timeout_s : float
        The timeout that expired [s].
    output : str
        Whatever output the command had produced before it was killed.
    console_log : pathlib.Path or None
        The VM's console log (kept for diagnosis); ``None`` on the native path.
    """

    def __init__(self, message: str, *, timeout_s: float, output: str, console_log: Path | None = None) -> None:
        super().__init__(message)
        self.timeout_s = timeout_s
        self.output = output
        self.console_log = console_log
