"""A campaign's bus fault cases: ``[[bus_fault]]`` tables read into ``hil fiu`` faults.

Run by :mod:`hil.campaign.bus_runs`; read here, below it, so the campaign file's reader needs no nodes.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from hil.fiu.faults import BusFault, Wire
from hil.fiu.plan import FaultFileError
from hil.fiu.plan import _read_fault as _read_fiu_fault
from hil.fiu.plan import _Table as _FiuTable

DETECTION_BUDGET_TICKS = 3
"""Issue 15's budget: a lost, late or corrupted frame stream detected within 3 ticks at 1 kHz."""


@dataclass(frozen=True)
class BusCase:
    """One bus fault case of a campaign: a name and the ``hil fiu`` fault(s) it applies.

    Attributes
    ----------
    name : str
    faults : tuple of BusFault
        Read by the fault files' reader (:mod:`hil.fiu.plan`), times in s of the lockstep clock.
    target : str
        The messages it acts on, for the table (``FbForce``, ``CmdCurrent``...).
    kind : str
        The first fault's kind.
    seed : int
        Seed of the faults' random draws.
    """

    name: str
    faults: tuple[BusFault, ...]
    target: str
    kind: str
    seed: int = 0

    @property
    def start_s(self) -> float:
        return min(f.start_s for f in self.faults)


def read_bus_case(source: str, key: str, table: Mapping[str, Any], wire: Wire | None = None) -> BusCase:
    """A campaign's ``[[bus_fault]]`` table: ``name``, optional ``seed``, then one fiu fault's keys.

    Raises
    ------
    FaultFileError
        A key the fault files' reader refuses (names the source and the key).
    """
    data = dict(table)
    name = data.pop("name", None)
    if not isinstance(name, str) or not name or "@" in name:
        raise FaultFileError(source, f"{key}.name", f"is required: a name without '@', got {name!r}")
    seed = data.pop("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise FaultFileError(source, f"{key}.seed", f"must be an integer >= 0, got {seed!r}")
    wire = wire or Wire()
    fault = _read_fiu_fault(_FiuTable(source, key, data), wire)
    if fault.kind == "flood":
        target = f"id 0x{getattr(fault, 'flood_id', 0):X} onto {'/'.join(s.value for s in getattr(fault, 'sides', ()))}"
    else:
        names = sorted(wire.by_id[i].name if i in wire.by_id else f"0x{i:X}" for i in fault.targets)
        target = ", ".join(names)
    return BusCase(name, (fault,), target, fault.kind, seed)


__all__ = ["DETECTION_BUDGET_TICKS", "BusCase", "read_bus_case"]
