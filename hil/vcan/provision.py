"""``hil vcan setup``: install and cache what the VM path needs, idempotently.

Steps, each skipped when already done:

1. Debian packages ``qemu-system-x86 busybox-static kmod cpio can-utils`` (``apt-get update``
   first when the package lists are missing or stale).
2. The Debian kernel package that ``linux-image-amd64`` depends on, fetched with
   ``apt-get download`` and unpacked with ``dpkg -x`` into
   ``<cache>/kernel/<version>/``.
3. Its modules at ``/lib/modules/<version>`` (hard-linked from the cache when on the
   same filesystem, copied otherwise), then ``depmod -a <version>``.
4. ``virtme-ng==1.42`` installed into the running interpreter's environment.

Stdlib only.
"""

from __future__ import annotations

import importlib.metadata
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from hil.vcan.errors import VcanSetupError
from hil.vcan.probe import (
    COMPLETE_MARKER,
    CURRENT_FILE,
    VIRTME_NG_VERSION,
    CachedKernel,
    cache_dir,
    find_cached_kernel,
    kernel_for_version,
)

#: Debian packages the VM path needs (``--no-install-recommends``). ``can-utils``: the tier's realtime
#: tests record the bus with its ``candump`` (C), which the guest runs from the shared root filesystem;
#: python-can's ``can.logger``, the fallback, formats every frame in Python on the VM's two emulated CPUs.
APT_PACKAGES: tuple[str, ...] = ("qemu-system-x86", "busybox-static", "kmod", "cpio", "can-utils")

#: Debian metapackage whose dependency names the current kernel package.
KERNEL_METAPACKAGE = "linux-image-amd64"

#: Package lists older than this are refreshed before installing [s].
APT_LISTS_MAX_AGE_S = 6 * 3600.0

_APT_LISTS = Path("/var/lib/apt/lists")


@dataclass
class SetupReport:
    """What ``setup`` did.

    Attributes
    ----------
    kernel : CachedKernel or None
        The kernel now cached and installed.
    steps : list of (str, float)
        ``(description, duration [s])`` for each step that did work; skipped steps
        are listed with duration 0.
    """

    kernel: CachedKernel | None = None
    steps: list[tuple[str, float]] = field(default_factory=list)

    @property
    def total_s(self) -> float:
        """Total time spent [s]."""
        return sum(duration for _, duration in self.steps)


def _run(cmd: Sequence[str], *, step: str, cwd: Path | None = None) -> str:
    """Run a setup command; raise :class:`VcanSetupError` with its tail on failure."""
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    try:
        proc = subprocess.run(list(cmd), cwd=cwd, env=env, capture_output=True, text=True, check=False)
    except FileNotFoundError as exc:
        raise VcanSetupError(f"{step}: `{cmd[0]}` not found ({exc.strerror})") from exc
    if proc.returncode != 0:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-3:])
        raise VcanSetupError(f"{step}: `{shlex.join(cmd)}` exited {proc.returncode}: {tail}")
    return proc.stdout


def apt_package_installed(package: str) -> bool:
    """Return whether Debian package ``package`` is installed (``dpkg-query``)."""
    try:
        proc = subprocess.run(
            ["dpkg-query", "-W", "-f=${Status}", package], capture_output=True, text=True, check=False
        )
    except FileNotFoundError:
        return False
    return proc.returncode == 0 and proc.stdout.strip().endswith(" installed")


def apt_lists_fresh(max_age_s: float = APT_LISTS_MAX_AGE_S) -> bool:
    """Return whether the apt package lists exist and are younger than ``max_age_s``."""
    try:
        lists = [entry for entry in _APT_LISTS.iterdir() if "_Packages" in entry.name]
    except OSError:
        return False
    if not lists:
        return False
    newest = max(entry.stat().st_mtime for entry in lists)
    return time.time() - newest < max_age_s


def virtme_ng_installed(version: str = VIRTME_NG_VERSION) -> bool:
    """Return whether ``virtme-ng==version`` is installed in this interpreter's environment."""
    try:
        return importlib.metadata.version("virtme-ng") == version
    except importlib.metadata.PackageNotFoundError:
        return False


def parse_kernel_package(apt_cache_depends_output: str) -> str:
    """Extract the kernel package name from ``apt-cache depends linux-image-amd64``.

    Parameters
    ----------
    apt_cache_depends_output : str
        The command's stdout, e.g. ``"linux-image-amd64\\n  Depends: linux-image-6.1.0-50-amd64\\n"``.

    Returns
    -------
    str
        e.g. ``"linux-image-6.1.0-50-amd64"``.

    Raises
    ------
    VcanSetupError
        If no ``Depends: linux-image-<version>`` line is present.
    """
    for line in apt_cache_depends_output.splitlines():
        key, _, value = line.strip().partition(":")
        value = value.strip().strip("<>")
        if key.strip() == "Depends" and value.startswith("linux-image-") and value != KERNEL_METAPACKAGE:
            return value
    raise VcanSetupError(
        f"kernel: `apt-cache depends {KERNEL_METAPACKAGE}` names no linux-image-<version> dependency "
        f"(is this a Debian host with {KERNEL_METAPACKAGE} in its sources?)"
    )


def missing_pieces(cache: Path | None = None) -> list[str]:
    """List what ``setup`` would still have to do (read-only, works without root)."""
    missing = [f"apt package {pkg}" for pkg in APT_PACKAGES if not apt_package_installed(pkg)]
    kernel = find_cached_kernel(cache)
    if kernel is None:
        missing.append("cached Debian kernel")
    elif not kernel.modules_installed:
        missing.append(f"modules at {kernel.modules_dir}")
    if not virtme_ng_installed():
        missing.append(f"virtme-ng=={VIRTME_NG_VERSION} in {sys.prefix}")
    return missing


class _Apt:
    """Runs ``apt-get update`` at most once per setup, and only when needed."""

    def __init__(self, log: Callable[[str], None]) -> None:
        self._log = log
        self._updated = False

    def update(self, *, force: bool = False) -> bool:
        if self._updated or (not force and apt_lists_fresh()):
            return False
        self._log("apt-get update")
        _run(["apt-get", "update"], step="apt-get update")
        self._updated = True
        return True

    def run_with_retry(self, cmd: Sequence[str], *, step: str, cwd: Path | None = None) -> str:
        """Run an apt command; on failure refresh the lists once and retry."""
        try:
            return _run(cmd, step=step, cwd=cwd)
        except VcanSetupError:
            if not self.update(force=True):
                raise
            return _run(cmd, step=step, cwd=cwd)


def _install_modules(kernel: CachedKernel) -> None:
    source = kernel.root / "lib" / "modules" / kernel.version
    if not source.is_dir():
        raise VcanSetupError(f"modules: {source} missing from the unpacked kernel package")
    target = kernel.modules_dir
    if target.exists() or target.is_symlink():
        # A partial copy from an interrupted setup: start again.
        if target.is_symlink() or target.is_file():
            target.unlink()
        else:
            shutil.rmtree(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    # Hard links cost no space or time when the cache shares the filesystem.
    try:
        _run(["cp", "-al", str(source), str(target)], step="modules")
    except VcanSetupError:
        shutil.rmtree(target, ignore_errors=True)
        _run(["cp", "-a", str(source), str(target)], step="modules")
    _run(["depmod", "-a", kernel.version], step="modules")


def _fetch_kernel(package: str, version: str, cache: Path, apt: _Apt, log: Callable[[str], None]) -> None:
    kernel = kernel_for_version(version, cache)
    kernel.root.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix=".download-", dir=kernel.root.parent) as download:
        download_dir = Path(download)
        log(f"apt-get download {package}")
        apt.update()
        apt.run_with_retry(["apt-get", "download", package], step="kernel download", cwd=download_dir)
        debs = sorted(download_dir.glob("*.deb"))
        if not debs:
            raise VcanSetupError(f"kernel download: `apt-get download {package}` produced no .deb")
        unpacked = download_dir / "root"
        log(f"dpkg -x {debs[0].name}")
        _run(["dpkg", "-x", str(debs[0]), str(unpacked)], step="kernel unpack")
        if kernel.root.exists():
            shutil.rmtree(kernel.root)
        unpacked.rename(kernel.root)
    (kernel.root / COMPLETE_MARKER).write_text(f"{package}\n")


def setup_vm_path(*, cache: Path | None = None, log: Callable[[str], None] = print) -> SetupReport:
    """Install and cache everything the VM path needs (idempotent).

    Parameters
    ----------
    cache : pathlib.Path, optional
        Cache directory; default :func:`hil.vcan.probe.cache_dir`.
    log : callable
        Receives one line per action taken.

    Returns
    -------
    SetupReport
        The installed kernel and the time each step took.

    Raises
    ------
    VcanSetupError
        When not root while something needs root (the message lists what is missing
        and the exact commands to run), or when a step fails.
    """
    cache = cache if cache is not None else cache_dir()
    if os.geteuid() != 0:
        missing = missing_pieces(cache)
        if not missing:
            return SetupReport(kernel=find_cached_kernel(cache), steps=[("nothing to do", 0.0)])
        missing_apt = [pkg for pkg in APT_PACKAGES if not apt_package_installed(pkg)]
        apt_commands = (
            f"sudo apt-get update && sudo apt-get install -y --no-install-recommends {' '.join(missing_apt)} && "
            if missing_apt
            else ""
        )
        raise VcanSetupError(
            f"setup needs root (missing: {', '.join(missing)}); run: "
            f"{apt_commands}sudo {shlex.quote(sys.executable)} -m hil.vcan setup"
        )

    report = SetupReport()
    apt = _Apt(log)

    started = time.monotonic()
    missing_apt = [pkg for pkg in APT_PACKAGES if not apt_package_installed(pkg)]
    if missing_apt:
        apt.update()
        log("apt-get install " + " ".join(missing_apt))
        apt.run_with_retry(
            ["apt-get", "install", "-y", "--no-install-recommends", *missing_apt], step="apt-get install"
        )
        report.steps.append(("apt packages " + " ".join(missing_apt), time.monotonic() - started))
    else:
        report.steps.append(("apt packages already installed", 0.0))

    started = time.monotonic()
    package = parse_kernel_package(
        apt.run_with_retry(["apt-cache", "depends", KERNEL_METAPACKAGE], step="kernel lookup")
    )
    version = package.removeprefix("linux-image-")
    kernel = kernel_for_version(version, cache)
    if (kernel.root / COMPLETE_MARKER).is_file() and kernel.vmlinuz.is_file():
        report.steps.append((f"kernel {version} already cached", time.monotonic() - started))
    else:
        _fetch_kernel(package, version, cache, apt, log)
        if not kernel.vmlinuz.is_file():
            raise VcanSetupError(f"kernel unpack: {kernel.vmlinuz} missing after dpkg -x")
        report.steps.append((f"kernel {version} downloaded and unpacked", time.monotonic() - started))

    started = time.monotonic()
    if kernel.modules_installed:
        report.steps.append((f"modules at {kernel.modules_dir} already installed", 0.0))
    else:
        log(f"install modules at {kernel.modules_dir}; depmod -a {version}")
        _install_modules(kernel)
        report.steps.append((f"modules at {kernel.modules_dir} + depmod", time.monotonic() - started))

    started = time.monotonic()
    if virtme_ng_installed():
        report.steps.append((f"virtme-ng {VIRTME_NG_VERSION} already installed", 0.0))
    else:
        log(f"{sys.executable} -m pip install virtme-ng=={VIRTME_NG_VERSION}")
        _run(
            [
                sys.executable,
                "-m",
                "pip",
                "install",
                "--disable-pip-version-check",
                "-q",
                f"virtme-ng=={VIRTME_NG_VERSION}",
            ],
            step="pip install virtme-ng",
        )
        report.steps.append((f"virtme-ng {VIRTME_NG_VERSION} installed", time.monotonic() - started))

    (cache / "kernel" / CURRENT_FILE).write_text(f"{version}\n")
    report.kernel = kernel
    return report
