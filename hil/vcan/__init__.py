"""A real SocketCAN ``vcan0`` for tests, also on hosts whose kernel has none.

On a SocketCAN host the command runs directly; elsewhere inside a small virtme-ng
VM (software emulation) that boots a cached Debian kernel over the host's root
filesystem. See ``docs/vcan-runner.md``. Stdlib only at import time.

Public API
----------
native_socketcan_available()            whether this kernel has SocketCAN raw sockets
native_vcan_available(channel="vcan0")  whether ``channel`` exists, is up and can be bound
vm_available()                          whether the VM path is installed (``hil vcan setup``)
run_in_vcan(cmd, ...) -> CompletedRun   run a command with a real, up vcan0
setup_vm_path(...) -> SetupReport       install / cache what the VM path needs
"""

from hil.vcan.errors import VcanRunTimeoutError, VcanSetupError, VcanUnavailableError
from hil.vcan.probe import (
    CachedKernel,
    VmStatus,
    cache_dir,
    native_socketcan_available,
    native_vcan_available,
    vm_available,
    vm_status,
)
from hil.vcan.provision import SetupReport, setup_vm_path
from hil.vcan.runner import CompletedRun, run_in_vcan

__all__ = [
    "CachedKernel",
    "CompletedRun",
    "SetupReport",
    "VcanRunTimeoutError",
    "VcanSetupError",
    "VcanUnavailableError",
    "VmStatus",
    "cache_dir",
    "native_socketcan_available",
    "native_vcan_available",
    "run_in_vcan",
    "setup_vm_path",
    "vm_available",
    "vm_status",
]
