"""Run the vcan0 test tier the best way this host allows (called by ``make test`` / ``make test-vcan``).

* a host with SocketCAN: the tier runs natively on ``vcan0`` (created if needed, as root);
* a host without it (like our CI machines): the tier runs inside the VM against a real ``vcan0``,
  if the VM path is installed; installing it changes the machine, so that is ``make vcan-setup``'s
  job, never this script's;
* neither possible: one line saying what is missing and how to get it, and exit 0 on a developer
  machine, but exit 1 under ``CI=true`` (a tier that should run but cannot is a failure, never a skip).

On the host (where it is 40-60x faster than in the emulated guest), before the VM boots: the
project's bytecode is compiled (the guest's filesystem is read-only, it would compile every module
at every start) and the controllers' designs are saved into the read-write folder
(``HIL_VCAN_DESIGN_DIR``); while the VM boots, on the other CPU: numba's cache is built for the
portable CPU into that folder (``hil.vcan.numba_cache``), and the guest waits for it before pytest
starts. Every part's time is printed.

Extra arguments are passed to pytest (default ``--durations=0``); a path among them (a file of
``tests/vcan``) is run instead of the whole folder.
"""

from __future__ import annotations

import compileall
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from hil.vcan import VcanUnavailableError, native_socketcan_available, run_in_vcan, vm_available, vm_status
from hil.vcan.numba_cache import NumbaCacheError, build_cache, cache_env
from hil.vcan.runner import default_rwdir, project_root

#: The tier's limit, VM boot included [s].
TIER_TIMEOUT_S = 1500.0
#: Sources whose bytecode the guest reads.
COMPILED_PACKAGES = ("hil", "plant_emulator", "tests")
#: The controllers' designs the tier's tests run, by the name the tests ask for: ``hil design`` arguments.
#: Used once ``hil design --save FILE`` exists (the tests then pass ``hil controller --design FILE``).
TIER_DESIGNS: dict[str, tuple[str, ...]] = {
    "paper-lockstep": ("--scenario", "paper", "--law", "paper"),
    # The realtime tests' 50 Hz VM loop applies a command one period after its sample: a latency of one period.
    "none-50hz": ("--scenario", "paper", "--law", "none", "--period", "0.02", "--set", "command_latency_s=0.02"),
}
#: The designs of ``tests/vcan/bench_realtime.py``'s other loops (law paper, one period of latency), saved
#: only when that benchmark is named on the command line (each costs the host a few seconds).
BENCH_DESIGNS: dict[str, tuple[str, ...]] = {
    "paper-125hz": ("--scenario", "paper", "--law", "paper", "--period", "0.008", "--set", "command_latency_s=0.008"),
    "paper-250hz": ("--scenario", "paper", "--law", "paper", "--period", "0.004", "--set", "command_latency_s=0.004"),
}
BENCH_MODULE = "bench_realtime.py"
#: The VM's niceness on the host (``HIL_VCAN_NICE`` overrides): its two emulated CPUs are two host threads,
#: and with a busy loop on the host (CI's load test) the one sharing a core with it got half of that core in
#: slices of milliseconds, so the node on it stalled for several 4 ms periods at a time and the 250 Hz
#: ``paper`` loop diverged; ahead of the host's batch jobs the guest keeps its CPUs, as the rig's own loops
#: run under ``SCHED_FIFO`` on a host (docs/vcan-runner.md, "Realtime in the VM").
VM_NICE = -10


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() in {"true", "1", "yes"}


def unavailable(reason: str) -> int:
    if in_ci():
        print(f"vcan tier FAILED to run (CI=true): {reason}", file=sys.stderr)
        return 1
    print(f"vcan tier skipped: {reason}")
    return 0


def part(name: str, seconds: float, detail: str = "") -> None:
    print(f"[time] {name:<22} {seconds:7.1f} s{'  ' + detail if detail else ''}", flush=True)


def compile_bytecode(root: Path) -> int:
    """Write the project's ``__pycache__`` on the host; return how many packages compiled cleanly."""
    ok = 0
    for package in COMPILED_PACKAGES:
        if (root / package).is_dir():
            ok += bool(compileall.compile_dir(root / package, quiet=1, workers=0))
    return ok


def save_designs(folder: Path, designs: dict[str, tuple[str, ...]] = TIER_DESIGNS) -> list[str]:
    """Save ``designs`` (name: ``hil design`` arguments) into ``folder``, if ``hil design`` can (``--save``).

    Returns the names saved; none while ``hil design`` has no ``--save``.
    """
    hil = [sys.executable, "-m", "hil"]
    helptext = subprocess.run([*hil, "design", "--help"], capture_output=True, text=True, check=False).stdout
    if "--save" not in helptext:
        return []
    folder.mkdir(parents=True, exist_ok=True)
    saved = []
    for name, args in designs.items():
        proc = subprocess.run(
            [*hil, "design", *args, "--save", str(folder / f"{name}.npz")], capture_output=True, text=True, check=False
        )
        if proc.returncode != 0:
            raise RuntimeError(f"hil design {' '.join(args)} --save failed: {proc.stderr.strip()[-400:]}")
        saved.append(name)
    return saved


def main(argv: list[str]) -> int:
    started = time.monotonic()
    native = native_socketcan_available()
    if not native and not vm_available():
        missing = "; ".join(vm_status().missing)
        return unavailable(
            f"no SocketCAN here and the VM path is not installed (missing: {missing}); "
            "get it with `make vcan-setup` (root: apt packages, a kernel) or run `make check`"
        )
    root = project_root()
    rwdir = default_rwdir(root)
    rwdir.mkdir(parents=True, exist_ok=True)
    env: dict[str, str] = {}

    t = time.monotonic()
    compiled = compile_bytecode(root)
    part("host: bytecode", time.monotonic() - t, f"{compiled}/{len(COMPILED_PACKAGES)} packages compiled")

    # The guest's numba cache is built on the host while the VM boots (both take some 25 s, each on
    # one of the two CPUs); the guest's command waits for the build's marker before pytest starts.
    cache = rwdir / "numba-cache"
    env.update(cache_env(cache))
    cache_ready = rwdir / "numba-cache.ready"
    cache_ready.unlink(missing_ok=True)
    cache_failed = rwdir / "numba-cache.failed"
    cache_failed.unlink(missing_ok=True)
    cache_part: list[tuple[float, str]] = []

    def build_guest_cache() -> None:
        t = time.monotonic()
        try:
            build = build_cache(cache)
        except (NumbaCacheError, subprocess.TimeoutExpired) as exc:
            cache_failed.write_text(f"vcan tier: numba cache for the guest: {exc}\n")
        else:
            cache_part.append(
                (
                    time.monotonic() - t,
                    f"{len(build.modules)} kernel modules ({', '.join(build.modules) or 'none yet'}) into {cache}"
                    ", built while the VM booted",
                )
            )
        finally:
            cache_ready.touch()

    builder = threading.Thread(target=build_guest_cache, name="numba-cache", daemon=True)
    builder.start()

    t = time.monotonic()
    try:
        bench = any(Path(a).name == BENCH_MODULE for a in argv)
        designs = save_designs(rwdir / "designs", {**TIER_DESIGNS, **BENCH_DESIGNS} if bench else TIER_DESIGNS)
    except RuntimeError as exc:
        print(f"vcan tier: {exc}", file=sys.stderr)
        return 1
    if designs:
        env["HIL_VCAN_DESIGN_DIR"] = str(rwdir / "designs")
    part(
        "host: designs",
        time.monotonic() - t,
        ", ".join(designs) if designs else "none (hil design has no --save yet: the controllers design in the VM)",
    )

    # No hypothesis or xdist plugin: the tier uses neither (it runs one test at a time, its nodes are the
    # parallel part), and loading hypothesis cost some 25 s of the VM's start-up.
    pytest = [
        sys.executable,
        "-m",
        "pytest",
        "-p",
        "no:cacheprovider",
        "-p",
        "no:hypothesispytest",
        "-p",
        "no:xdist",
        "-m",
        "vcan",
        "-rA",
        "-s",
        # The tier's folder, unless a path is named (a module of it that is no test_*.py, such as
        # tests/vcan/bench_realtime.py: pytest drops a file named beside the folder that holds it).
        *([] if any(not a.startswith("-") and Path(a).exists() for a in argv) else ["tests/vcan"]),
        *(argv or ["--durations=0"]),
    ]
    # In the guest: wait for the host's cache build (its marker on the shared folder), stop with its error
    # if it failed, else run pytest.
    waiting = [
        "sh",
        "-c",
        'while [ ! -e "$0" ]; do sleep 0.2; done; if [ -e "$1" ]; then cat "$1" >&2; exit 1; fi; shift; exec "$@"',
        str(cache_ready),
        str(cache_failed),
        *pytest,
    ]
    try:
        result = run_in_vcan(
            waiting,
            rwdirs=[rwdir],
            env=env,
            stream=sys.stdout,
            status_stream=sys.stderr,
            timeout_s=TIER_TIMEOUT_S,
            nice=int(os.environ.get("HIL_VCAN_NICE", VM_NICE)),
        )
    except VcanUnavailableError as exc:
        return unavailable(str(exc))
    finally:
        builder.join()
    for seconds, detail in cache_part:
        part("host: numba cache", seconds, detail)
    if cache_failed.exists():
        print(cache_failed.read_text().strip(), file=sys.stderr)
        return 1
    where = "in the VM" if result.used_vm else "natively"
    if result.used_vm:
        part("VM boot", result.boot_s)
    part("vcan tier", result.total_s - result.boot_s, f"pytest {where}, exit {result.returncode}")
    part("vcan tier, all parts", time.monotonic() - started, f"kernel {result.kernel}")
    return int(result.returncode)


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
