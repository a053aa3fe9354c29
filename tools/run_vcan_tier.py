"""Run the vcan0 test tier the best way this host allows (called by ``make test``).

* a host with SocketCAN: the tier runs natively on ``vcan0`` (created if needed, as root);
* a host without it (like our CI machines): the VM path is installed if missing (root),
  then the tier runs inside the VM against a real ``vcan0``;
* neither possible: one line saying why, and exit 0 on a developer machine, but exit 1
  under ``CI=true`` (a tier that should run but cannot is a failure, never a skip).

Extra arguments are passed to pytest.
"""

from __future__ import annotations

import os
import sys
import time

from hil.vcan import (
    VcanSetupError,
    VcanUnavailableError,
    native_socketcan_available,
    run_in_vcan,
    setup_vm_path,
    vm_available,
)


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in {"true", "1", "yes"}


def unavailable(reason: str) -> int:
    if in_ci():
        print(f"vcan tier FAILED to run (CI=true): {reason}", file=sys.stderr)
        return 1
    print(f"vcan tier skipped: {reason}")
    return 0


def main(argv: list[str]) -> int:
    if not native_socketcan_available() and not vm_available():
        try:
            setup_vm_path(log=lambda line: print(f"vcan setup: {line}", flush=True))
        except VcanSetupError as exc:
            return unavailable(str(exc).splitlines()[0] if str(exc) else "the VM path cannot be installed")
    pytest = [sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-m", "vcan", "-rA", "-s", "tests/vcan",
              *argv]
    started = time.monotonic()
    try:
        result = run_in_vcan(pytest, stream=sys.stdout, status_stream=sys.stderr, timeout_s=1500)
    except VcanUnavailableError as exc:
        return unavailable(str(exc))
    where = "in the VM" if result.used_vm else "natively"
    print(f"vcan tier ran {where} on kernel {result.kernel}: exit {result.returncode} "
          f"after {time.monotonic() - started:.0f} s", flush=True)
    return int(result.returncode)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
