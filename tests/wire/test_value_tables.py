"""One source per fact: the rig's mode and node-state integers are the DBC's value tables.

The DBC says what each raw value of ``ModeCmd<n>`` / ``ChannelMode<n>`` and of the heartbeat
``<Node>NodeState`` means; :mod:`hil.rig.frames` names those integers (``MODE_*``, ``NODE_*``) and
the plant emulator maps them onto :class:`plant_emulator.model.ChannelMode`.  These tests fail
when one of them drifts from the DBC.
"""

from __future__ import annotations

import pytest

from hil.rig import frames
from hil.wire.database import load_database
from plant_emulator.model import ChannelMode
from plant_emulator.node import _MODE_OF_RAW, _RAW_OF_MODE


def _value_table(signal: str) -> dict[str, int]:
    """The DBC value table of ``signal``, name (upper case) -> raw value."""
    db = load_database()
    tables = [s.choices for m in db.messages for s in m.signals if s.name == signal]
    assert len(tables) == 1, f"{signal} must be in exactly one message"
    choices = tables[0]
    assert choices, f"{signal} has no value table in the DBC"
    return {str(name).upper(): int(raw) for raw, name in choices.items()}


def _constants(prefix: str) -> dict[str, int]:
    """The integer constants ``<prefix><NAME>`` of :mod:`hil.rig.frames`, NAME -> value."""
    return {
        name.removeprefix(prefix): value
        for name, value in vars(frames).items()
        if name.startswith(prefix) and isinstance(value, int)
    }


@pytest.mark.parametrize("signal", frames.MODE_CMD_SIGNALS + frames.MODE_SIGNALS)
def test_mode_constants_are_the_dbc_value_table(signal: str) -> None:
    assert _constants("MODE_") == _value_table(signal)


@pytest.mark.parametrize("signal", ["CtrlNodeState", "ActNodeState"])
def test_node_state_constants_are_the_dbc_value_table(signal: str) -> None:
    assert _constants("NODE_") == _value_table(signal)


def test_channel_mode_enum_names_the_dbc_modes() -> None:
    assert {mode.name for mode in ChannelMode} == set(_value_table(frames.MODE_SIGNALS[0]))


def test_emulator_maps_every_dbc_mode_both_ways_by_name() -> None:
    table = _value_table(frames.MODE_CMD_SIGNALS[0])
    assert {raw: mode.name for raw, mode in _MODE_OF_RAW.items()} == {raw: name for name, raw in table.items()}
    assert {mode: raw for raw, mode in _MODE_OF_RAW.items()} == _RAW_OF_MODE
