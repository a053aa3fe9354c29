"""What this host offers for SocketCAN: native support, a vcan interface, the VM path.

Every function here only looks (the one exception, :func:`probe_vcan_creation`, adds
and at once deletes a throw-away interface). Stdlib only.
"""

from __future__ import annotations

import os
import re
import shutil
import socket
import subprocess
import sys
import sysconfig
from dataclasses import dataclass
from pathlib import Path

#: Where the host kernel's modules must sit for ``modprobe`` / virtme-ng to find them.
MODULES_ROOT = Path("/lib/modules")

#: The virtme-ng release the VM path was validated with.
VIRTME_NG_VERSION = "1.42"

#: Name of the throw-away interface :func:`probe_vcan_creation` adds and deletes (<= 15 chars).
PROBE_INTERFACE = "hilvcanprobe"

# IFF_UP from <linux/if.h>: bit 0 of /sys/class/net/<name>/flags.
_IFF_UP = 0x1


def cache_dir() -> Path:
    """Return the runner's cache directory (outside the repository).

    Returns
    -------
    pathlib.Path
        ``$HIL_CACHE`` if set, else ``~/.cache/rudder-hil``. Not created here.
    """
    override = os.environ.get("HIL_CACHE")
    if override:
        return Path(override).expanduser().resolve()
    return Path.home() / ".cache" / "rudder-hil"


def socketcan_error() -> str | None:
    """Try to open a raw CAN socket.

    Returns
    -------
    str or None
        ``None`` if ``socket(AF_CAN, SOCK_RAW, CAN_RAW)`` works, else why not.
    """
    if not hasattr(socket, "AF_CAN") or not hasattr(socket, "CAN_RAW"):
        return "this Python has no socket.AF_CAN (not Linux?)"
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except OSError as exc:
        return f"socket(AF_CAN, SOCK_RAW, CAN_RAW) failed: {exc}"
    sock.close()
    return None


def native_socketcan_available() -> bool:
    """Return whether the running kernel supports SocketCAN raw sockets."""
    return socketcan_error() is None


def interface_state(channel: str) -> str:
    """Return ``"up"``, ``"down"`` or ``"missing"`` for a network interface.

    Parameters
    ----------
    channel : str
        Interface name, e.g. ``"vcan0"``.
    """
    flags_path = Path("/sys/class/net") / channel / "flags"
    try:
        flags = int(flags_path.read_text().strip(), 16)
    except (OSError, ValueError):
        return "missing"
    return "up" if flags & _IFF_UP else "down"


def native_vcan_available(channel: str = "vcan0") -> bool:
    """Return whether a real SocketCAN interface ``channel`` is usable right now.

    True when the kernel has SocketCAN, the interface exists and is up, and a raw CAN
    socket can be bound to it. This is what the ``vcan`` test tier needs.

    Parameters
    ----------
    channel : str
        Interface name, default ``"vcan0"``.
    """
    if socketcan_error() is not None or interface_state(channel) != "up":
        return False
    try:
        with socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW) as sock:
            sock.bind((channel,))
    except OSError:
        return False
    return True


def probe_vcan_creation() -> str | None:
    """Check whether ``ip link add ... type vcan`` works, without leaving anything behind.

    Loads the ``vcan`` module if ``modprobe`` exists, adds the throw-away interface
    :data:`PROBE_INTERFACE` and deletes it again.

    Returns
    -------
    str or None
        ``None`` if a vcan interface can be created, else why not.
    """
    ip = shutil.which("ip")
    if ip is None:
        return "`ip` (iproute2) is not installed"
    modprobe = shutil.which("modprobe")
    if modprobe is not None:
        subprocess.run([modprobe, "vcan"], capture_output=True, check=False)
    added = subprocess.run(
        [ip, "link", "add", "dev", PROBE_INTERFACE, "type", "vcan"], capture_output=True, text=True, check=False
    )
    if added.returncode != 0:
        reason = (added.stderr or added.stdout).strip().splitlines()
        return f"`ip link add dev {PROBE_INTERFACE} type vcan` failed: {reason[-1] if reason else added.returncode}"
    subprocess.run([ip, "link", "delete", PROBE_INTERFACE], capture_output=True, check=False)
    return None


@dataclass(frozen=True)
class CachedKernel:
    """A Debian kernel unpacked into the cache by ``hil vcan setup``.

    Attributes
    ----------
    version : str
        Kernel release, e.g. ``"6.1.0-50-amd64"`` (what ``uname -r`` prints in the guest).
    root : pathlib.Path
        The ``dpkg -x`` tree: ``<cache>/kernel/<version>``.
    vmlinuz : pathlib.Path
        The bootable image ``<root>/boot/vmlinuz-<version>``.
    modules_dir : pathlib.Path
        Where its modules must be installed: ``/lib/modules/<version>``.
    """

    version: str
    root: Path
    vmlinuz: Path
    modules_dir: Path

    @property
    def modules_installed(self) -> bool:
        """Whether the modules sit at :attr:`modules_dir` with a ``depmod`` index."""
        return (self.modules_dir / "modules.dep").is_file() and (self.modules_dir / "kernel").is_dir()


#: File inside a cached kernel directory written once ``dpkg -x`` completed.
COMPLETE_MARKER = ".complete"
#: File in ``<cache>/kernel`` naming the version the last ``setup`` installed.
CURRENT_FILE = "current"


def kernel_for_version(version: str, cache: Path | None = None) -> CachedKernel:
    """Return the cache layout for kernel ``version`` (whether or not it exists yet)."""
    root = (cache if cache is not None else cache_dir()) / "kernel" / version
    return CachedKernel(
        version=version,
        root=root,
        vmlinuz=root / "boot" / f"vmlinuz-{version}",
        modules_dir=MODULES_ROOT / version,
    )


def _version_key(version: str) -> list[int]:
    return [int(part) for part in re.findall(r"\d+", version)]


def find_cached_kernel(cache: Path | None = None) -> CachedKernel | None:
    """Return the cached kernel to boot, or ``None`` if ``setup`` has not cached one.

    Prefers the version named in ``<cache>/kernel/current``; otherwise the newest
    complete one.
    """
    kernel_root = (cache if cache is not None else cache_dir()) / "kernel"
    if not kernel_root.is_dir():
        return None
    candidates: list[str] = []
    current = kernel_root / CURRENT_FILE
    if current.is_file():
        candidates.append(current.read_text().strip())
    others = [entry.name for entry in kernel_root.iterdir() if entry.is_dir()]
    candidates.extend(sorted(others, key=_version_key, reverse=True))
    for version in candidates:
        if not version:
            continue
        kernel = kernel_for_version(version, cache)
        if (kernel.root / COMPLETE_MARKER).is_file() and kernel.vmlinuz.is_file():
            return kernel
    return None


def find_vng() -> Path | None:
    """Return the ``vng`` (virtme-ng) executable: next to this interpreter first, then PATH."""
    candidates = [Path(sysconfig.get_path("scripts")) / "vng", Path(sys.executable).parent / "vng"]
    for candidate in candidates:
        if candidate.is_file() and os.access(candidate, os.X_OK):
            return candidate
    found = shutil.which("vng")
    return Path(found) if found else None


def find_qemu() -> Path | None:
    """Return ``qemu-system-x86_64`` if it is on PATH."""
    found = shutil.which("qemu-system-x86_64")
    return Path(found) if found else None


@dataclass(frozen=True)
class VmStatus:
    """What the VM path has and lacks.

    Attributes
    ----------
    qemu : pathlib.Path or None
        ``qemu-system-x86_64``.
    vng : pathlib.Path or None
        virtme-ng's ``vng``.
    kernel : CachedKernel or None
        The cached Debian kernel.
    busybox : pathlib.Path or None
        ``busybox`` (virtme-ng builds its initramfs from it).
    missing : tuple of str
        One short phrase per missing piece; empty when the VM path is ready.
    """

    qemu: Path | None
    vng: Path | None
    kernel: CachedKernel | None
    busybox: Path | None
    missing: tuple[str, ...]

    @property
    def ready(self) -> bool:
        """Whether everything the VM path needs is in place."""
        return not self.missing


def vm_status(cache: Path | None = None) -> VmStatus:
    """Inspect the VM path (qemu, busybox, cached kernel and its modules, virtme-ng)."""
    qemu = find_qemu()
    vng = find_vng()
    kernel = find_cached_kernel(cache)
    busybox_found = shutil.which("busybox")
    busybox = Path(busybox_found) if busybox_found else None
    missing: list[str] = []
    if qemu is None:
        missing.append("qemu-system-x86_64 (apt package qemu-system-x86)")
    if busybox is None:
        missing.append("busybox (apt package busybox-static)")
    if kernel is None:
        missing.append(f"a cached Debian kernel under {(cache or cache_dir()) / 'kernel'}")
    elif not kernel.modules_installed:
        missing.append(f"kernel modules at {kernel.modules_dir} (with depmod index)")
    if vng is None:
        missing.append(f"virtme-ng (vng) in {sys.prefix}")
    return VmStatus(qemu=qemu, vng=vng, kernel=kernel, busybox=busybox, missing=tuple(missing))


def vm_available(cache: Path | None = None) -> bool:
    """Return whether the VM path can boot a guest with a real ``vcan0`` right now."""
    return vm_status(cache).ready
