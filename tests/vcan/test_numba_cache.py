"""Host-side tests of the VM's numba cache (``hil.vcan.numba_cache``): the variables reach the guest,
and a cache built for the portable CPU in one folder is loaded, not compiled again, by another process
with the same two variables (a tiny kernel of this test's own, made with ``hil.jit.kernel``)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from hil.vcan.numba_cache import NUMBA_ENV_NAMES, build_cache, cache_env, kernel_modules
from hil.vcan.runner import select_guest_env

TINY_KERNEL = textwrap.dedent(
    """
    import numpy as np

    from hil.jit import kernel, register_warm_up


    @kernel
    def scaled_sum(gain, x):
        total = 0.0
        for value in x:
            total += gain * value
        return total


    @register_warm_up(__name__)
    def _warm_up():
        scaled_sum(2.0, np.ones(3))
    """
)

#: Run in a second process: warm up, then say what numba's dispatcher did for the kernel.
REPORT = textwrap.dedent(
    """
    import json, tinykernel
    from hil.jit import warm_up
    warm_up()
    stats = tinykernel.scaled_sum.stats
    print(json.dumps({"hits": sum(stats.cache_hits.values()), "misses": sum(stats.cache_misses.values()),
                      "result": tinykernel.scaled_sum(0.5, __import__("numpy").arange(4.0))}))
    """
)


def _base_env(module_dir: Path) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("NUMBA_")}
    env["PYTHONPATH"] = os.pathsep.join([str(module_dir), env.get("PYTHONPATH", "")]).rstrip(os.pathsep)
    return env


def _report(env: dict[str, str]) -> dict[str, float]:
    proc = subprocess.run(
        [sys.executable, "-c", REPORT], env=env, capture_output=True, text=True, timeout=300, check=False
    )
    assert proc.returncode == 0, proc.stderr
    result: dict[str, float] = json.loads(proc.stdout.splitlines()[-1])
    return result


def test_the_numba_variables_are_forwarded_into_the_guest(tmp_path: Path) -> None:
    host = {"PATH": "/usr/bin", **cache_env(tmp_path / "numba-cache"), "NUMBA_OTHER": "not asked for"}
    env = select_guest_env(host, rwdir=tmp_path, channel="vcan0")
    assert env["NUMBA_CPU_NAME"] == "generic"
    assert env["NUMBA_CACHE_DIR"] == str(tmp_path / "numba-cache")
    assert "NUMBA_OTHER" not in env
    assert set(cache_env(tmp_path)) == set(NUMBA_ENV_NAMES)


@pytest.mark.slow
def test_a_portable_cache_built_once_is_loaded_not_compiled_by_the_next_process(tmp_path: Path) -> None:
    module_dir = tmp_path / "src"
    module_dir.mkdir()
    (module_dir / "tinykernel.py").write_text(TINY_KERNEL)
    cache_dir = tmp_path / "rw" / "numba-cache"
    base = _base_env(module_dir)

    build = build_cache(cache_dir, modules=["tinykernel"], env=base)
    assert build.modules == ("tinykernel",)
    assert list(build.hooks_s) == ["tinykernel"]
    assert list(cache_dir.rglob("*.nbi")), "no numba index in the cache folder"
    assert not list(module_dir.rglob("*.nbi")), "the cache went beside the source, not into NUMBA_CACHE_DIR"

    same = _report({**base, **cache_env(cache_dir)})
    assert (same["hits"], same["misses"]) == (1, 0), same
    assert same["result"] == 3.0  # 0.5 * (0 + 1 + 2 + 3): the loaded code computes
    # The cache is keyed by the CPU: a process compiling for this host's CPU cannot use it.
    host_cpu = _report({**base, "NUMBA_CACHE_DIR": str(cache_dir)})
    assert host_cpu["misses"] == 1 and host_cpu["hits"] == 0, host_cpu


def test_kernel_modules_are_those_importing_hil_jit_at_top_level(tmp_path: Path) -> None:
    for relative, text in {
        "hil/__init__.py": "",
        "hil/jit.py": "import numba\n",
        "hil/control/kernels.py": "import numpy as np\nfrom hil.jit import kernel, register_warm_up\n",
        "hil/vcan/forked.py": "def preload():\n    from hil.jit import warm_up\n",
        "plant_emulator/kernels.py": "import hil.jit\n",
        "plant_emulator/model.py": "# kernels live in plant_emulator.kernels (hil.jit)\nimport numpy\n",
    }.items():
        path = tmp_path / relative
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    assert kernel_modules(tmp_path) == ["hil.control.kernels", "plant_emulator.kernels"]
    assert kernel_modules(tmp_path / "empty") == []
