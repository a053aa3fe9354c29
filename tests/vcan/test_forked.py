"""Host-side tests of ``hil.vcan.forked``: a forked child runs ``python -m`` / ``python SCRIPT`` as a
fresh interpreter would (argv, cwd, environment, output, exit status, signals, ``atexit``), with the
parent's imports already done."""

from __future__ import annotations

import atexit
import os
import signal
import subprocess
import sys
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from hil.vcan.forked import fork_python, preload

TIMEOUT_S = 60.0

CHILD_MAIN = textwrap.dedent(
    """
    import atexit, os, sys
    import forkprobe_pkg.marker
    atexit.register(lambda: print("child atexit ran", flush=True))
    print("argv", sys.argv[1:])
    print("name", __name__)
    print("cwd", os.getcwd())
    print("env", os.environ.get("FORKPROBE_VALUE"))
    print("stdin", repr(sys.stdin.read()))
    sys.stderr.write("to stderr\\n")
    sys.exit(int(sys.argv[1]))
    """
)


@pytest.fixture
def probe_package(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> Iterator[Path]:
    """A package ``forkprobe_pkg`` on sys.path: ``__main__`` prints what the child sees, ``marker``
    appends a line to ``imports.log`` each time it is imported."""
    package = tmp_path / "forkprobe_pkg"
    package.mkdir()
    (package / "__init__.py").write_text("")
    (package / "__main__.py").write_text(CHILD_MAIN)
    log = tmp_path / "imports.log"
    (package / "marker.py").write_text(f"with open({str(log)!r}, 'a') as f:\n    f.write('imported\\n')\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    yield tmp_path
    for name in [m for m in sys.modules if m.startswith("forkprobe_pkg")]:
        del sys.modules[name]


def test_a_forked_module_sees_what_a_fresh_interpreter_sees(probe_package: Path) -> None:
    workdir = probe_package / "work"
    workdir.mkdir()
    env = {**os.environ, "FORKPROBE_VALUE": "it's here", "PYTHONPATH": str(probe_package)}
    command = ["-m", "forkprobe_pkg", "3", "--flag"]
    child = fork_python(command, env=env, cwd=workdir)
    out, _ = child.communicate(timeout=TIMEOUT_S)
    fresh = subprocess.run(
        [sys.executable, *command],
        env=env,
        cwd=workdir,
        capture_output=True,
        text=True,
        stdin=subprocess.DEVNULL,
        timeout=TIMEOUT_S,
        check=False,
    )

    assert child.pid != os.getpid()
    assert child.returncode == fresh.returncode == 3
    assert sorted(out.splitlines()) == sorted((fresh.stdout + fresh.stderr).splitlines())
    assert f"cwd {workdir}" in out.splitlines() and "child atexit ran" in out.splitlines()
    assert "argv ['3', '--flag']" in out and "name __main__" in out and "stdin ''" in out


def test_a_preloaded_module_is_not_imported_again_in_the_child(probe_package: Path) -> None:
    took = preload(["forkprobe_pkg.marker"], warm_up=False)
    assert list(took) == ["forkprobe_pkg.marker"]
    child = fork_python(["-m", "forkprobe_pkg", "0"])
    out, _ = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == 0, out
    assert (probe_package / "imports.log").read_text().splitlines() == ["imported"]


def test_the_parents_atexit_handlers_do_not_run_in_the_child(tmp_path: Path) -> None:
    marker = tmp_path / "parent-atexit"

    def parent_handler() -> None:
        marker.write_text("ran")

    atexit.register(parent_handler)
    try:
        script = tmp_path / "quiet.py"
        script.write_text("print('ok')\n")
        child = fork_python([str(script)])
        assert child.communicate(timeout=TIMEOUT_S) == ("ok\n", None)
        assert child.returncode == 0
        assert not marker.exists()
    finally:
        atexit.unregister(parent_handler)


def test_an_uncaught_exception_gives_exit_status_1_and_its_traceback(tmp_path: Path) -> None:
    script = tmp_path / "boom.py"
    script.write_text("raise RuntimeError('boom in the child')\n")
    child = fork_python([str(script)])
    out, _ = child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == 1
    assert "Traceback" in out and "RuntimeError: boom in the child" in out


def _wait_for_line(path: Path) -> None:
    deadline = time.monotonic() + TIMEOUT_S
    while not path.exists() or not path.read_text().endswith("\n"):
        assert time.monotonic() < deadline, f"{path} never written"
        time.sleep(0.02)


def test_signals_reach_the_child_with_the_handlers_a_fresh_interpreter_has(tmp_path: Path) -> None:
    # The parent (pytest) ignores nothing and may have handlers of its own: the child starts from defaults.
    previous = signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        script = tmp_path / "sleeper.py"
        script.write_text("import sys, time\nopen(sys.argv[1], 'w').write('up\\n')\ntime.sleep(600)\n")
        children = {}
        for sig in (signal.SIGTERM, signal.SIGINT, signal.SIGKILL):
            ready = tmp_path / f"ready-{sig.name}"
            children[sig] = fork_python([str(script), str(ready)])
            _wait_for_line(ready)  # its own handlers are in place once it runs its script
        for sig, child in children.items():
            child.send_signal(sig)
            child.communicate(timeout=TIMEOUT_S)
        by_term, by_int, by_kill = children.values()
        assert by_term.returncode == -signal.SIGTERM
        assert by_int.returncode == -signal.SIGINT  # KeyboardInterrupt uncaught, as CPython ends then
        assert by_kill.returncode == -signal.SIGKILL
    finally:
        signal.signal(signal.SIGTERM, previous)


def test_a_child_that_runs_past_its_wait_raises_timeout_expired_and_can_be_killed(tmp_path: Path) -> None:
    script = tmp_path / "forever.py"
    script.write_text("import time\ntime.sleep(600)\n")
    child = fork_python([str(script)])
    with pytest.raises(subprocess.TimeoutExpired):
        child.wait(timeout=0.2)
    assert child.poll() is None
    child.kill()
    child.communicate(timeout=TIMEOUT_S)
    assert child.returncode == -signal.SIGKILL
    child.kill()  # reaped already: nothing is signalled


@pytest.mark.parametrize("args", [[], ["-c", "pass"], ["-m"]])
def test_fork_python_rejects_what_it_cannot_run(args: list[str]) -> None:
    with pytest.raises(ValueError, match="expected"):
        fork_python(args)


def test_preload_warms_the_kernels_of_the_modules_it_imported(
    probe_package: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import hil.jit

    monkeypatch.setattr(hil.jit, "_WARM_UPS", {})  # this test's registry only; restored afterwards
    (probe_package / "forkprobe_pkg" / "kernels.py").write_text(
        "from hil.jit import register_warm_up\n\n\n"
        "@register_warm_up(__name__)\ndef _warm():\n    WARMED.append(__name__)\n\n\nWARMED = []\n"
    )
    took = preload(["forkprobe_pkg.kernels"])
    warmed = sys.modules["forkprobe_pkg.kernels"].WARMED
    assert warmed == ["forkprobe_pkg.kernels"]
    assert list(took) == ["forkprobe_pkg.kernels", "hil.jit.warm_up"]
    assert list(preload(["forkprobe_pkg.kernels"], warm_up=False)) == ["forkprobe_pkg.kernels"]
