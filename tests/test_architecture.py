"""The one-way package graph: import-linter's contracts, no import cycles, a light ``hil controller``.

The contracts live in pyproject.toml (``[tool.importlinter]``) and run in ``make lint``; these
tests show they hold on the tree and fail on a forbidden import, that grimp finds no cycle
among the modules of ``hil`` and ``plant_emulator``, and that the controller's command line
loads neither the plant nor scipy.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import grimp
import pytest

REPO = Path(__file__).resolve().parents[1]
LINT_IMPORTS = Path(sys.executable).with_name("lint-imports")
CONTRACTS = (
    "The plant emulator does not import the controller side",
    "The layers under the CLI do not import the plant emulator",
    "Control laws are pure numpy: no CAN, no wire, rig, runtime or telemetry",
    "The rig interface layer is below both nodes",
    "The wire, the parameters and telemetry are below the rig and the nodes",
    "Nothing below the CLI imports it",
    "The package graph is the picture's bands",
)


def _lint_imports(root: Path) -> subprocess.CompletedProcess[str]:
    """``lint-imports`` on the packages under ``root`` with the contracts of ``root/pyproject.toml``."""
    env = {**os.environ, "PYTHONPATH": str(root)}
    return subprocess.run(
        [str(LINT_IMPORTS), "--no-cache"], cwd=root, env=env, capture_output=True, text=True, timeout=120
    )


def _copy_tree(tmp_path: Path) -> Path:
    root = tmp_path / "tree"
    for package in ("hil", "plant_emulator"):
        shutil.copytree(REPO / package, root / package, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(REPO / "pyproject.toml", root / "pyproject.toml")
    return root


def _append(root: Path, module: str, code: str) -> None:
    path = root / (module.replace(".", "/") + ".py")
    path.write_text(path.read_text() + "\n\n" + textwrap.dedent(code))


def _verdicts(output: str) -> dict[str, str]:
    verdicts = {}
    for line in output.splitlines():
        for name in CONTRACTS:
            if line.startswith(name + " "):
                verdicts[name] = line.rsplit(" ", 1)[1]
    return verdicts


def test_the_tree_keeps_every_contract() -> None:
    result = _lint_imports(REPO)
    assert result.returncode == 0, result.stdout + result.stderr
    assert _verdicts(result.stdout) == dict.fromkeys(CONTRACTS, "KEPT")


def test_a_forbidden_import_breaks_its_contract(tmp_path: Path) -> None:
    root = _copy_tree(tmp_path)
    # One forbidden import per contract; the control one is inside a function (lazy imports count).
    _append(root, "plant_emulator.truth", "from hil.control import settings as _settings")
    _append(root, "hil.wire.schedule", "from plant_emulator import truth as _truth")
    _append(
        root,
        "hil.control.sync_law",
        """
        def _lazy_bus() -> object:
            import can

            return can
        """,
    )
    _append(root, "hil.rig.clock", "from hil.runtime import health as _health")
    _append(root, "hil.params", "from hil.rig import clock as _clock")
    _append(root, "hil.sim", "from hil.cli import results as _results")
    _append(root, "hil.scenario", "from hil.wire import e2e as _e2e")  # a sideways import: the bands only
    result = _lint_imports(root)
    assert result.returncode != 0
    assert _verdicts(result.stdout) == dict.fromkeys(CONTRACTS, "BROKEN"), result.stdout
    assert "hil.control.sync_law -> can" in result.stdout
    assert "hil.scenario is not allowed to import hil.wire" in result.stdout


def test_a_type_checking_import_breaks_nothing(tmp_path: Path) -> None:
    root = _copy_tree(tmp_path)
    _append(
        root,
        "hil.params",
        """
        from typing import TYPE_CHECKING

        if TYPE_CHECKING:
            from plant_emulator.model import Plant
        """,
    )
    result = _lint_imports(root)
    assert result.returncode == 0, result.stdout + result.stderr


def import_cycles(graph: grimp.ImportGraph) -> list[list[str]]:
    """Strongly connected sets of more than one module (Tarjan), each sorted; empty: no cycle.

    A module importing itself is not a cycle (``hil.telemetry.worker`` does, run as ``__main__``).
    """
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []
    counter = 0
    for start in sorted(graph.modules):
        if start in index:
            continue
        work = [(start, iter(sorted(graph.find_modules_directly_imported_by(start))))]
        index[start] = low[start] = counter
        counter += 1
        stack.append(start)
        on_stack.add(start)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.find_modules_directly_imported_by(child)))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    cycles.append(sorted(component))
    return cycles


def test_the_cycle_finder_finds_a_cycle() -> None:
    graph = grimp.ImportGraph()
    for importer, imported in (("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")):
        graph.add_import(importer=importer, imported=imported)
    assert import_cycles(graph) == [["p.a", "p.b", "p.c"]]


def test_no_import_cycle_in_hil_and_plant_emulator() -> None:
    # In-function imports count (they run); `if TYPE_CHECKING:` imports do not.
    graph = grimp.build_graph("hil", "plant_emulator", exclude_type_checking_imports=True, cache_dir=None)
    assert "hil.control.registry" in graph.modules and "plant_emulator.node" in graph.modules
    assert import_cycles(graph) == []


_REPORT = """
import json, sys
from hil.cli import main
try:
    code = main(sys.argv[1:])
except SystemExit as exc:
    code = exc.code
print(json.dumps({"code": code, "modules": sorted(sys.modules)}))
"""


def _modules_after(*argv: str, cwd: Path) -> tuple[int, list[str]]:
    result = subprocess.run(
        [sys.executable, "-c", _REPORT, *argv], cwd=cwd, capture_output=True, text=True, timeout=300
    )
    report = json.loads(result.stdout.strip().splitlines()[-1])
    return int(report["code"]), list(report["modules"])


def _heavy(modules: list[str]) -> list[str]:
    """The plant's modules, the design's own modules, and scipy's public subpackages.

    Not counted: scipy's package root and private helpers, which ``import numba`` loads (10 ms),
    and, once numba is loaded, ``scipy.linalg``: numba's CPU target looks up BLAS there
    (``numba.np.linalg.ensure_blas``) at the first compiled call, whatever the kernel does.
    ``scipy.signal`` and the pole placement, observer and Lyapunov modules are the design's.
    """
    numba_loaded = "numba" in modules

    def counts(module: str) -> bool:
        top, _, rest = module.partition(".")
        if top == "plant_emulator" or module in ("hil.control.modal", "hil.control.observer", "hil.control.lyapunov"):
            return True
        sub = rest.split(".")[0]
        if top != "scipy" or not sub or sub.startswith("_") or sub == "version":
            return False
        return not (numba_loaded and sub == "linalg")

    return [m for m in modules if counts(m)]


def test_hil_controller_help_loads_neither_the_plant_nor_scipy(tmp_path: Path) -> None:
    code, modules = _modules_after("controller", "--help", cwd=tmp_path)
    assert code == 0
    assert "hil.cli.controller" in modules
    assert _heavy(modules) == []
    assert "hil.cli.sim" not in modules and "hil.analysis.compare" not in modules
    assert "hil.runtime.controller_node" not in modules  # the node and its law load in run()


@pytest.fixture(scope="module")
def realtime_design(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The paper law's checked design for a realtime controller on the packaged paper scenario."""
    from hil.cli import main

    path = tmp_path_factory.mktemp("design") / "paper.npz"
    assert main(["design", "--scenario", "paper", "--law", "paper", "--save", str(path)]) == 0
    return path


def _controller_run(tmp_path: Path, *extra: str) -> list[str]:
    """``hil controller`` on a python-can bus with no actuators on it: it starts, waits, gives up, reports."""
    code, modules = _modules_after(
        "controller",
        "-i",
        "virtual",
        "-c",
        f"arch-{os.getpid()}",
        "--scenario",
        "paper",
        "--law",
        "paper",
        "--duration",
        "0.05",
        "--startup-timeout",
        "0.2",
        "--rerun",
        "none",
        "--run-dir",
        str(tmp_path / "run"),
        *extra,
        cwd=tmp_path,
    )
    assert code == 0
    assert "hil.runtime.controller_node" in modules
    return modules


def test_a_controller_run_from_a_design_file_loads_neither_the_plant_nor_scipy(
    tmp_path: Path, realtime_design: Path
) -> None:
    modules = _controller_run(tmp_path, "--design", str(realtime_design))
    assert "hil.control.design_file" in modules
    assert _heavy(modules) == []


def test_a_controller_run_that_designs_loads_scipy_but_not_the_plant(tmp_path: Path) -> None:
    modules = _controller_run(tmp_path)
    assert "scipy.signal" in modules and "scipy.linalg" in modules  # the design at start: what --design saves
    assert [m for m in modules if m.startswith("plant_emulator")] == []


def test_the_cli_law_names_mirror_the_registry() -> None:
    from hil.cli.common import LAW_NAMES as CLI_LAW_NAMES
    from hil.control.registry import LAW_NAMES

    assert CLI_LAW_NAMES == LAW_NAMES
