"""Numba's on-disk cache for the VM, built on the host before the boot.

The VM's root filesystem is read-only (no cache beside the sources) and its emulated CPU is not
the host's (a cache keyed by the host CPU would miss there), and a compile in the VM costs 40 to
60 times the host's. So the tier builds the cache on the host with ``NUMBA_CPU_NAME=generic``
(no CPU features: code any x86-64 runs) into a folder the guest gets read-write, and the guest
runs with the same two variables (forwarded by :func:`hil.vcan.runner.select_guest_env`): it
loads what the host compiled.

``python -m hil.vcan.numba_cache`` imports every module of the project that defines kernels
(whose source imports :mod:`hil.jit` at the top level; none is fine), calls :func:`hil.jit.warm_up` and prints
one JSON line: the modules, the seconds each warm-up hook took. :func:`build_cache` runs it in
a subprocess with :func:`cache_env` (numba reads both variables when it is first imported).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

#: The CPU numba compiles for when the cache must load on another machine.
PORTABLE_CPU_NAME = "generic"
#: The variables that choose numba's target CPU and its cache folder.
NUMBA_ENV_NAMES: tuple[str, str] = ("NUMBA_CPU_NAME", "NUMBA_CACHE_DIR")
#: Packages searched for kernel modules.
KERNEL_PACKAGES: tuple[str, ...] = ("hil", "plant_emulator")

_USES_JIT = re.compile(r"^(from\s+hil\.jit\s+import|from\s+hil\s+import\s+jit\b|import\s+hil\.jit\b)", re.M)


@dataclass(frozen=True)
class CacheBuild:
    """What :func:`build_cache` did.

    Attributes
    ----------
    cache_dir : pathlib.Path
        The cache folder (``NUMBA_CACHE_DIR``).
    modules : tuple of str
        Kernel modules imported (possibly none).
    hooks_s : dict
        Seconds each warm-up hook took, by name.
    total_s : float
        Wall-clock time of the whole build, interpreter start-up included [s].
    """

    cache_dir: Path
    modules: tuple[str, ...]
    hooks_s: dict[str, float]
    total_s: float


class NumbaCacheError(RuntimeError):
    """The cache could not be built (a kernel module failed to import or to compile)."""


def cache_env(cache_dir: Path) -> dict[str, str]:
    """The environment that builds, and later loads, a portable cache in ``cache_dir``."""
    return {"NUMBA_CPU_NAME": PORTABLE_CPU_NAME, "NUMBA_CACHE_DIR": str(cache_dir)}


def kernel_modules(root: Path | None = None) -> list[str]:
    """Dotted names of the project's modules whose source imports :mod:`hil.jit`.

    Parameters
    ----------
    root : pathlib.Path, optional
        Folder holding the packages (default: the one this package is installed from).
    """
    base = root if root is not None else Path(__file__).resolve().parents[2]
    found = []
    for package in KERNEL_PACKAGES:
        for path in sorted((base / package).rglob("*.py")):
            relative = path.relative_to(base).with_suffix("")
            name = ".".join(relative.parts)
            if name in ("hil.jit", "hil.vcan.numba_cache") or relative.name == "__main__":
                continue
            if _USES_JIT.search(path.read_text(errors="replace")):
                found.append(name.removesuffix(".__init__"))
    return found


def warm_kernels(modules: Sequence[str]) -> dict[str, float]:
    """Import ``modules`` and compile (or load) every registered kernel; seconds per warm-up hook."""
    import importlib

    for name in modules:
        importlib.import_module(name)
    from hil.jit import warm_up

    return warm_up()


def build_cache(
    cache_dir: Path,
    *,
    modules: Sequence[str] | None = None,
    env: Mapping[str, str] | None = None,
    timeout_s: float = 900.0,
) -> CacheBuild:
    """Fill ``cache_dir`` with every kernel compiled for the portable CPU, in a fresh interpreter.

    Parameters
    ----------
    cache_dir : pathlib.Path
        Created if missing.
    modules : sequence of str, optional
        Kernel modules (default :func:`kernel_modules`).
    env : mapping, optional
        Base environment of the subprocess (default this process's); :func:`cache_env` is laid over it.
    timeout_s : float
        Limit for the build [s].

    Raises
    ------
    NumbaCacheError
        If the subprocess fails or prints no result.
    """
    cache_dir.mkdir(parents=True, exist_ok=True)
    names = list(kernel_modules() if modules is None else modules)
    started = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-m", "hil.vcan.numba_cache", *names],
        env={**(os.environ if env is None else env), **cache_env(cache_dir)},
        capture_output=True,
        text=True,
        timeout=timeout_s,
        check=False,
    )
    total_s = time.monotonic() - started
    lines = [line for line in proc.stdout.splitlines() if line.startswith("{")]
    if proc.returncode != 0 or not lines:
        tail = " | ".join((proc.stderr or proc.stdout).strip().splitlines()[-5:])
        raise NumbaCacheError(f"building the numba cache in {cache_dir} failed (exit {proc.returncode}): {tail}")
    result = json.loads(lines[-1])
    return CacheBuild(
        cache_dir=cache_dir,
        modules=tuple(result["modules"]),
        hooks_s={str(k): float(v) for k, v in result["hooks_s"].items()},
        total_s=total_s,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Warm the given kernel modules (default: all found) in this process; print one JSON line."""
    parser = argparse.ArgumentParser(prog="python -m hil.vcan.numba_cache", description=__doc__)
    parser.add_argument("modules", nargs="*", help="kernel modules to import (default: every module using hil.jit)")
    args = parser.parse_args(argv)
    modules = args.modules or kernel_modules()
    hooks_s = warm_kernels(modules)
    print(
        json.dumps(
            {"modules": modules, "hooks_s": hooks_s, "env": {name: os.environ.get(name) for name in NUMBA_ENV_NAMES}}
        ),
        flush=True,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
