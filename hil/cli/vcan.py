"""``hil vcan``: a real SocketCAN ``vcan0`` for tests (natively or in a virtme-ng VM).

Subcommands
-----------
check   one line per path (native SocketCAN, vcan0, VM); exit 0 if one can give a vcan0
setup   install and cache what the VM path needs (root; idempotent)
run     ``hil vcan run [options] -- CMD ...``: run CMD with a real, up vcan0, return its exit status

Also runnable as ``python -m hil.vcan ...``. Stdlib only.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable, Sequence

from hil.vcan.errors import VcanRunTimeoutError, VcanSetupError, VcanUnavailableError
from hil.vcan.probe import (
    interface_state,
    native_vcan_available,
    probe_vcan_creation,
    socketcan_error,
    vm_status,
)
from hil.vcan.provision import setup_vm_path
from hil.vcan.runner import (
    DEFAULT_CPUS,
    DEFAULT_MEMORY,
    DEFAULT_TIMEOUT_S,
    TIMEOUT_EXIT_STATUS,
    run_in_vcan,
)

#: Exit status when no path can give a vcan0 (or setup failed).
UNAVAILABLE_EXIT_STATUS = 3


def _error(message: str) -> None:
    print(f"hil vcan: error: {message}", file=sys.stderr, flush=True)


def split_command(words: Sequence[str]) -> list[str]:
    """Return the command after ``run``'s options, without the separating ``--``."""
    command = list(words)
    if command and command[0] == "--":
        command = command[1:]
    return command


def parse_env_options(values: Sequence[str]) -> tuple[list[str], dict[str, str]]:
    """Split ``--env`` values into names to forward and ``NAME=VALUE`` settings.

    Raises
    ------
    ValueError
        On an empty name.
    """
    names: list[str] = []
    settings: dict[str, str] = {}
    for value in values:
        name, sep, setting = value.partition("=")
        if not name:
            raise ValueError(f"--env {value!r}: empty variable name")
        if sep:
            settings[name] = setting
        else:
            names.append(name)
    return names, settings


def run_check(args: argparse.Namespace) -> int:
    """Print one line per path and exit 0 when some path can give a real vcan0."""
    channel: str = args.channel
    native_error = socketcan_error()
    print(f"native SocketCAN: {'yes' if native_error is None else 'no (' + native_error + ')'}")

    state = interface_state(channel)
    native_ok = native_vcan_available(channel)
    if native_ok:
        print(f"{channel}: exists and is up")
    else:
        creation_error = probe_vcan_creation()
        if state != "missing":
            print(f"{channel}: exists ({state})" + ("" if native_error is None else ", but no SocketCAN"))
            native_ok = native_error is None
        elif creation_error is None:
            print(f"{channel}: missing, can be created (hil vcan run creates it)")
            native_ok = native_error is None
        else:
            print(f"{channel}: missing, cannot be created ({creation_error})")

    status = vm_status()
    if status.ready and status.kernel is not None:
        print(
            f"VM path: ready (qemu {status.qemu}, kernel {status.kernel.version} at {status.kernel.vmlinuz}, "
            f"vng {status.vng}, KVM disabled)"
        )
    else:
        print(f"VM path: not ready (missing: {'; '.join(status.missing)}); run: {sys.executable} -m hil.vcan setup")

    if native_ok:
        print(f"result: a real {channel} is available natively")
        return 0
    if status.ready:
        print(f"result: a real {channel} is available inside the VM (hil vcan run -- CMD)")
        return 0
    print(f"result: no path gives a real {channel} here")
    return 1


def run_setup(args: argparse.Namespace) -> int:
    """Install what the VM path needs and print what each step took."""
    started = time.monotonic()
    try:
        report = setup_vm_path(log=lambda line: print(f"hil vcan setup: {line}", flush=True))
    except VcanSetupError as exc:
        _error(str(exc))
        return UNAVAILABLE_EXIT_STATUS
    for description, duration_s in report.steps:
        print(f"  {duration_s:6.1f} s  {description}")
    kernel = report.kernel.version if report.kernel is not None else "?"
    print(f"hil vcan setup: VM path ready (kernel {kernel}) in {time.monotonic() - started:.1f} s")
    return 0


def run_command(args: argparse.Namespace) -> int:
    """Run the command with a real vcan0; return its exit status."""
    command = split_command(args.command)
    if not command:
        _error("no command given: hil vcan run [options] -- CMD ...")
        return 2
    try:
        pass_env, extra_env = parse_env_options(args.env)
        completed = run_in_vcan(
            command,
            rwdirs=args.rwdir,
            timeout_s=args.timeout,
            env=extra_env,
            pass_env=pass_env,
            channel=args.channel,
            cpus=args.cpus,
            memory=args.memory,
            force_vm=args.force_vm,
            stream=sys.stdout,
            status_stream=None if args.quiet else sys.stderr,
            keep_exchange=args.keep_exchange,
        )
    except VcanRunTimeoutError as exc:
        _error(str(exc))
        return TIMEOUT_EXIT_STATUS
    except (VcanUnavailableError, ValueError) as exc:
        _error(str(exc))
        return UNAVAILABLE_EXIT_STATUS
    return completed.returncode


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the ``check`` / ``setup`` / ``run`` subcommands to ``parser``."""
    actions = parser.add_subparsers(dest="vcan_action", metavar="ACTION")
    actions.required = True

    check = actions.add_parser("check", help="say which path (native, VM) can give a real vcan0")
    check.add_argument("--channel", default="vcan0", help="interface name (default vcan0)")
    check.set_defaults(vcan_func=run_check)

    setup = actions.add_parser("setup", help="install and cache what the VM path needs (root, idempotent)")
    setup.set_defaults(vcan_func=run_setup)

    run = actions.add_parser(
        "run",
        help="run CMD with a real, up vcan0 (natively or in the VM) and return its exit status",
        description="Run CMD with a real, up vcan0. In the VM the host filesystem is read-only except the "
        "--rwdir folders (default: the project's runs/, exported as HIL_VCAN_RWDIR); run pytest with "
        "-p no:cacheprovider (the runner also sets PYTEST_ADDOPTS and PYTHONDONTWRITEBYTECODE=1).",
    )
    run.add_argument("--cpus", type=int, default=DEFAULT_CPUS, help=f"guest CPUs (default {DEFAULT_CPUS})")
    run.add_argument("--memory", default=DEFAULT_MEMORY, help=f"guest memory (default {DEFAULT_MEMORY})")
    run.add_argument(
        "--timeout",
        type=float,
        default=DEFAULT_TIMEOUT_S,
        help=f"kill the VM / command after this many seconds, boot included (default {DEFAULT_TIMEOUT_S:g})",
    )
    run.add_argument(
        "--rwdir",
        action="append",
        default=[],
        metavar="DIR",
        help="folder the command may write to (repeatable; the first is HIL_VCAN_RWDIR; default runs/)",
    )
    run.add_argument(
        "--env",
        action="append",
        default=[],
        metavar="NAME[=VALUE]",
        help="forward host variable NAME (or set NAME=VALUE) into the VM; PATH, VIRTUAL_ENV, CI, "
        "PYTHONPATH, NUMBA_CPU_NAME, NUMBA_CACHE_DIR and HIL_* are always forwarded",
    )
    run.add_argument("--channel", default="vcan0", help="interface name (default vcan0)")
    run.add_argument("--force-vm", action="store_true", help="use the VM even on a SocketCAN host")
    run.add_argument("--keep-exchange", action="store_true", help="keep the VM exchange folder (logs, script)")
    run.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    run.add_argument("command", nargs=argparse.REMAINDER, metavar="-- CMD ...", help="the command to run")
    run.set_defaults(vcan_func=run_command)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add the ``vcan`` subcommand to the ``hil`` parser."""
    parser = subparsers.add_parser(
        "vcan",
        help="a real SocketCAN vcan0 for tests (natively or in a virtme-ng VM)",
        description=__doc__.split("\n\n", 1)[0] if __doc__ else None,
    )
    add_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Dispatch to the chosen action (``check``, ``setup`` or ``run``)."""
    action: Callable[[argparse.Namespace], int] = args.vcan_func
    return int(action(args))


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``python -m hil.vcan``."""
    parser = argparse.ArgumentParser(prog="python -m hil.vcan", description=__doc__)
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
