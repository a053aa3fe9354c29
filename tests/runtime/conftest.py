"""Helpers: controller and emulator nodes on python-can's in-process bus (the fast unit tier)."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import pytest

from hil.control.registry import design_law, make_law, settings_for_law
from hil.params import RigParameters
from hil.runtime.controller_node import ControllerConfig, ControllerNode
from hil.runtime.health import HealthSettings
from plant_emulator.faults import FaultSet
from plant_emulator.model import Plant
from plant_emulator.node import EmulatorConfig, EmulatorNode
from plant_emulator.sensors import SensorConfig, SensorModel
from plant_emulator.truth import TruthWriter

_channels = itertools.count()
_DESIGNS: dict[tuple[str, RigParameters, bool], Any] = {}


def law(name: str = "paper", params: RigParameters | None = None, *, realtime: bool = False) -> Any:
    """A law designed and checked for the rig's command latency (the same in lockstep, realtime and sim).

    Designs are cached by the parameters' value (a frozen dataclass): every call makes a new
    ``RigParameters.paper()``, so an identity key never hit, and an ``id`` may be reused by other
    parameters once the first are freed.
    """
    params = params or RigParameters.paper()
    key = (name, params, realtime)
    if key not in _DESIGNS:
        settings = settings_for_law(name)
        _DESIGNS[key] = design_law(name, params, 1e-3, settings).design
    return make_law(name, _DESIGNS[key])


@dataclass
class Rig:
    controller: ControllerNode
    emulator: EmulatorNode
    buses: list[can.BusABC]
    truth_path: Path
    thread: threading.Thread | None = None

    def run_lockstep(self) -> None:
        self.thread = threading.Thread(target=self.emulator.run, daemon=True)
        self.thread.start()
        self.controller.run()
        self.emulator.stop()
        self.thread.join(5)

    def extra_bus(self) -> can.BusABC:
        bus = can.Bus(interface="virtual", channel=self.buses[0].channel_info.split()[-1])
        self.buses.append(bus)
        return bus


def make_rig(
    tmp_path: Path,
    *,
    lockstep: bool = True,
    duration_s: float = 0.3,
    law_name: str = "paper",
    faults: FaultSet | None = None,
    params: RigParameters | None = None,
    reference: Any = None,
    health: HealthSettings | None = None,
    seed: int = 1,
    command_latency_substeps: int = 0,
    fd: bool = False,
) -> Rig:
    params = params or RigParameters.paper()
    channel = f"rt-test-{next(_channels)}"
    buses = [can.Bus(interface="virtual", channel=channel) for _ in range(2)]
    truth = tmp_path / f"truth-{channel}.csv"
    emulator = EmulatorNode(
        buses[1],
        Plant(params, faults=faults),
        SensorModel(params, SensorConfig.ideal(), seed, faults=faults),
        EmulatorConfig(
            lockstep=lockstep,
            idle_exit_s=2.0,
            spin_s=0.0,
            duration_s=None if lockstep else duration_s,
            command_latency_substeps=command_latency_substeps,
        ),
        truth=TruthWriter(truth),
        log=lambda s: None,
    )
    controller = ControllerNode(
        buses[0],
        law(law_name, params, realtime=not lockstep),
        params,
        reference or (lambda t: 0.05 if t >= 0.01 else 0.0),
        ControllerConfig(lockstep=lockstep, duration_s=duration_s, spin_s=0.0, health=health or HealthSettings()),
        log=lambda s: None,
    )
    if fd:  # both nodes on the DBC's CAN FD frame layout (--fd)
        controller.use_fd()
        emulator.use_fd()
    return Rig(controller, emulator, buses, truth)


@pytest.fixture
def rigs(tmp_path: Path) -> Iterator[Any]:
    made: list[Rig] = []

    def factory(**kw: Any) -> Rig:
        rig = make_rig(tmp_path, **kw)
        made.append(rig)
        return rig

    yield factory
    for rig in made:
        for bus in rig.buses:
            bus.shutdown()
