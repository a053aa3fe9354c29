"""Host-side tests of the vcan runner's pure logic (no VM, no SocketCAN needed).

The generated guest script is run for real with ``sh`` on the host, with stand-ins
for the two tools it needs root and a vcan-capable kernel for (``modprobe``, ``ip``).
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from hil.cli.vcan import add_arguments, parse_env_options, split_command
from hil.vcan import VcanRunTimeoutError, run_in_vcan, vm_available
from hil.vcan.errors import VcanSetupError
from hil.vcan.probe import COMPLETE_MARKER, CURRENT_FILE, find_cached_kernel
from hil.vcan.provision import parse_kernel_package
from hil.vcan.runner import (
    GUEST_ENV,
    GUEST_SCRIPT,
    build_vng_command,
    project_root,
    read_guest_result,
    render_env_file,
    render_guest_script,
    select_guest_env,
)


def _stub_tools(folder: Path, *, ip_exit: int = 0) -> Path:
    """Write stand-in ``modprobe`` and ``ip`` that log their arguments; return the folder."""
    folder.mkdir()
    for name, status in (("modprobe", 0), ("ip", ip_exit)):
        tool = folder / name
        tool.write_text(f'#!/bin/sh\necho "{name} $*"\nexit {status}\n')
        tool.chmod(0o755)
    return folder


def _run_guest_script(tmp_path: Path, cmd: list[str], env: dict[str, str], *, ip_exit: int = 0) -> tuple[Path, Path]:
    exchange = tmp_path / "exchange"
    exchange.mkdir()
    workdir = tmp_path / "work dir with spaces"
    workdir.mkdir()
    (exchange / GUEST_ENV).write_text(render_env_file(env))
    script = exchange / GUEST_SCRIPT
    script.write_text(render_guest_script(cmd, exchange=exchange, cwd=workdir))
    stubs = _stub_tools(tmp_path / "stubs", ip_exit=ip_exit)
    host_path = f"{stubs}{os.pathsep}{os.environ.get('PATH', '/usr/bin:/bin')}"
    subprocess.run(["sh", str(script)], env={"PATH": host_path}, check=True, timeout=60)
    return exchange, workdir


def test_guest_script_runs_command_in_cwd_with_env_and_reports_status(tmp_path: Path) -> None:
    tricky = 'it\'s a "value" with $HOME and `backticks`'
    cmd = [
        sys.executable,
        "-c",
        "import os, sys; print(os.getcwd()); print(os.environ['HIL_TEST_VALUE']);"
        " print(os.environ['HIL_VCAN_KERNEL']); sys.stderr.write('to-stderr\\n'); sys.exit(5)",
    ]
    env = select_guest_env(
        {"HIL_TEST_VALUE": tricky, "PATH": os.environ.get("PATH", "/usr/bin:/bin")},
        rwdir=tmp_path,
        channel="vcan0",
    )
    exchange, workdir = _run_guest_script(tmp_path, cmd, env)

    result = read_guest_result(exchange)
    assert result.returncode == 5
    assert result.failure == ""
    assert result.kernel == os.uname().release
    lines = result.output.splitlines()
    # PYTHONUNBUFFERED (set by select_guest_env) keeps stdout and stderr in write order.
    assert lines == [str(workdir), tricky, os.uname().release, "to-stderr"]
    assert "ip link add dev vcan0 type vcan" in result.setup_log
    assert "ip link set up vcan0" in result.setup_log


def test_guest_script_reports_vcan_setup_failure_without_running_command(tmp_path: Path) -> None:
    marker = tmp_path / "command-ran"
    exchange, _ = _run_guest_script(tmp_path, ["touch", str(marker)], {}, ip_exit=2)

    result = read_guest_result(exchange)
    assert result.returncode is None
    assert "vcan0" in result.failure
    assert "ip link add" in result.setup_log
    assert not marker.exists()


def test_read_guest_result_of_empty_exchange_has_no_status(tmp_path: Path) -> None:
    result = read_guest_result(tmp_path)
    assert result.returncode is None
    assert (result.output, result.kernel, result.failure) == ("", "", "")


def test_render_env_file_rejects_names_the_shell_cannot_take() -> None:
    with pytest.raises(ValueError, match="not a valid shell name"):
        render_env_file({"BAD-NAME": "x"})


def test_render_guest_script_rejects_an_empty_command(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="empty"):
        render_guest_script([], exchange=tmp_path, cwd=tmp_path)


def test_select_guest_env_forwards_what_matters_only(tmp_path: Path) -> None:
    host = {
        "PATH": "/venv/bin:/usr/bin",
        "VIRTUAL_ENV": "/venv",
        "CI": "true",
        "HIL_SEED": "7",
        "SECRET_TOKEN": "do-not-forward",
        "EXTRA": "asked-for",
        "PYTEST_ADDOPTS": "-x",
    }
    env = select_guest_env(
        host, pass_env=["EXTRA", "UNSET_NAME"], extra_env={"HIL_SEED": "8"}, rwdir=tmp_path, channel="vcan0"
    )
    assert env["PATH"] == "/venv/bin:/usr/bin"
    assert env["VIRTUAL_ENV"] == "/venv"
    assert env["CI"] == "true"
    assert env["EXTRA"] == "asked-for"
    assert env["HIL_SEED"] == "8"  # explicit settings win over host values
    assert "SECRET_TOKEN" not in env
    assert "UNSET_NAME" not in env
    assert env["HIL_VCAN_RWDIR"] == str(tmp_path)
    assert env["PYTHONDONTWRITEBYTECODE"] == "1"
    assert shlex.split(env["PYTEST_ADDOPTS"]) == ["-x", "-p", "no:cacheprovider"]


def test_select_guest_env_does_not_repeat_cacheprovider_option(tmp_path: Path) -> None:
    env = select_guest_env({"PYTEST_ADDOPTS": "-p no:cacheprovider"}, rwdir=tmp_path, channel="vcan0")
    assert env["PYTEST_ADDOPTS"].count("no:cacheprovider") == 1


def test_build_vng_command_disables_kvm_and_shares_rwdirs_in_order(tmp_path: Path) -> None:
    script = tmp_path / "guest script.sh"
    cmd = build_vng_command(
        Path("/venv/bin/vng"),
        Path("/k/vmlinuz-6.1"),
        script,
        rwdirs=[tmp_path / "exchange", tmp_path / "runs"],
        cpus=2,
        memory="1G",
    )
    assert cmd[0] == "/venv/bin/vng"
    assert "--disable-kvm" in cmd
    assert "--verbose" in cmd
    assert cmd[cmd.index("--cpus") + 1] == "2"
    assert cmd[cmd.index("--memory") + 1] == "1G"
    assert [cmd[i + 1] for i, word in enumerate(cmd) if word == "--rwdir"] == [
        str(tmp_path / "exchange"),
        str(tmp_path / "runs"),
    ]
    assert cmd[cmd.index("--run") + 1] == "/k/vmlinuz-6.1"
    assert cmd[cmd.index("--user") + 1] == "root"
    assert shlex.split(cmd[cmd.index("--exec") + 1]) == ["sh", str(script)]


def test_build_vng_command_rejects_zero_cpus(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="cpus"):
        build_vng_command(Path("vng"), Path("vmlinuz"), tmp_path, rwdirs=[], cpus=0)


def test_parse_kernel_package_reads_the_depends_line() -> None:
    output = "linux-image-amd64\n  Depends: linux-image-6.1.0-58-amd64\n"
    assert parse_kernel_package(output) == "linux-image-6.1.0-58-amd64"


def test_parse_kernel_package_without_a_kernel_dependency_fails_clearly() -> None:
    with pytest.raises(VcanSetupError, match="linux-image"):
        parse_kernel_package("linux-image-amd64\n  Depends: <virtual-thing>\n")


def _fake_kernel(cache: Path, version: str, *, complete: bool = True) -> None:
    root = cache / "kernel" / version
    (root / "boot").mkdir(parents=True)
    (root / "boot" / f"vmlinuz-{version}").write_bytes(b"not a kernel")
    if complete:
        (root / COMPLETE_MARKER).write_text("linux-image\n")


def test_find_cached_kernel_prefers_current_and_ignores_incomplete(tmp_path: Path) -> None:
    assert find_cached_kernel(tmp_path) is None
    _fake_kernel(tmp_path, "6.1.0-50-amd64")
    _fake_kernel(tmp_path, "6.1.0-58-amd64")
    _fake_kernel(tmp_path, "6.1.0-60-amd64", complete=False)
    newest = find_cached_kernel(tmp_path)
    assert newest is not None and newest.version == "6.1.0-58-amd64"
    (tmp_path / "kernel" / CURRENT_FILE).write_text("6.1.0-50-amd64\n")
    current = find_cached_kernel(tmp_path)
    assert current is not None and current.version == "6.1.0-50-amd64"
    assert current.vmlinuz == tmp_path / "kernel" / "6.1.0-50-amd64" / "boot" / "vmlinuz-6.1.0-50-amd64"


def test_run_arguments_keep_the_command_after_the_separator_intact() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(
        ["run", "--timeout", "30", "--rwdir", "out", "--env", "FOO", "--", "pytest", "-m", "vcan", "--", "x"]
    )
    assert args.timeout == 30.0
    assert args.rwdir == ["out"]
    assert args.cpus == 2
    assert split_command(args.command) == ["pytest", "-m", "vcan", "--", "x"]


def test_parse_env_options_splits_names_and_settings() -> None:
    assert parse_env_options(["FOO", "BAR=1=2", "EMPTY="]) == (["FOO"], {"BAR": "1=2", "EMPTY": ""})
    with pytest.raises(ValueError, match="empty variable name"):
        parse_env_options(["=x"])


def test_project_root_is_found_from_a_subfolder() -> None:
    here = Path(__file__).resolve().parent
    root = project_root(here)
    assert (root / "pyproject.toml").is_file()
    assert here.is_relative_to(root)


@pytest.mark.slow
@pytest.mark.skipif(not vm_available(), reason="VM path not installed (run: python -m hil.vcan setup)")
def test_vm_run_past_its_timeout_is_killed_and_reported(tmp_path: Path) -> None:
    psutil = pytest.importorskip("psutil")
    with pytest.raises(VcanRunTimeoutError, match="timed out after 8 s") as caught:
        run_in_vcan(["sleep", "600"], rwdirs=[tmp_path], timeout_s=8.0, force_vm=True)
    console_log = caught.value.console_log
    assert console_log is not None and console_log.is_file()
    exchange = str(console_log.parent)
    survivors = [
        (proc.info["pid"], proc.info["status"], " ".join(proc.info["cmdline"] or [])[:120])
        for proc in psutil.process_iter(["pid", "cmdline", "status"])
        if proc.info["status"] != psutil.STATUS_ZOMBIE  # dead, waiting for init to reap it
        and any(exchange in part for part in (proc.info["cmdline"] or []))
    ]
    shutil.rmtree(exchange, ignore_errors=True)
    assert survivors == [], "vng / qemu of the timed-out run are still running"


def _tier_designs() -> dict[str, tuple[str, ...]]:
    """``TIER_DESIGNS`` and ``BENCH_DESIGNS`` of ``tools/run_vcan_tier.py`` (a script: loaded from its file)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("run_vcan_tier", project_root() / "tools" / "run_vcan_tier.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    designs: dict[str, tuple[str, ...]] = {**module.TIER_DESIGNS, **module.BENCH_DESIGNS}
    return designs


def _option(args: tuple[str, ...], name: str) -> list[str]:
    return [args[i + 1] for i, arg in enumerate(args[:-1]) if arg == name]


@pytest.mark.parametrize("loop_name", ["VM_50HZ", "VM_125HZ", "VM_250HZ"])
def test_each_realtime_loop_of_the_tier_runs_a_design_the_host_saves_for_it(loop_name: str) -> None:
    """The guest's controller refuses a design made for another law, period or latency (and would then
    design for a minute in the VM): the design the host saves under each realtime loop's name is made for
    that loop's law and period, for the command latency the controller is told."""
    from tests.vcan import test_two_process_loop as tier

    loop = getattr(tier, loop_name)
    design = _tier_designs()[loop.design]
    controller = loop.controller_args()
    assert _option(design, "--law") == _option(controller, "--law") == [loop.law]
    assert [float(p) for p in _option(design, "--period")] == [float(p) for p in _option(controller, "--period")]
    assert float(_option(controller, "--period")[0]) == loop.period_s
    assert _option(design, "--set") == _option(controller, "--set") == [f"command_latency_s={loop.period_s:g}"]
    emulator = loop.emulator_args()
    assert float(_option(emulator, "--period")[0]) == loop.period_s
    assert round(loop.period_s / float(_option(emulator, "--substep")[0]), 9).is_integer()


def test_the_vm_runs_at_the_niceness_asked_where_it_may() -> None:
    from hil.vcan.runner import niced

    cmd = ["vng", "--run", "k"]
    assert niced(cmd, 0) == (cmd, "")
    lowered, said = niced(cmd, -10, current=0, may_lower=True)
    assert lowered[1:] == ["-n", "-10", *cmd] and Path(lowered[0]).name == "nice" and said == ", nice -10"
    assert niced(cmd, -10, current=5, may_lower=True)[0][1:3] == ["-n", "-15"]  # nice -n is relative
    assert niced(cmd, -10, current=0, may_lower=False) == (cmd, ", nice 0 (asked -10: not permitted)")
    assert niced(cmd, 5, current=0, may_lower=False)[0][1:3] == ["-n", "5"]  # raising needs no privilege
