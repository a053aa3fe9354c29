"""Truth output: the emulator's full state trajectory, every sample, SI units, as CSV.

Each row is written and flushed at once, so a killed emulator leaves every row it
wrote intact (at most the row being written is cut short).
"""

from __future__ import annotations

import csv
import io
from pathlib import Path
from typing import TextIO

import numpy as np

from plant_emulator.model import PlantState

TRUTH_COLUMNS: tuple[str, ...] = (
    "tick",
    "t",
    "theta",
    "theta_dot",
    "x1",
    "x2",
    "x3",
    "v1",
    "v2",
    "v3",
    "P1",
    "P2",
    "P3",
    "xv1",
    "xv2",
    "xv3",
    "F1",
    "F2",
    "F3",
    "i1",
    "i2",
    "i3",
    "mode1",
    "mode2",
    "mode3",
    "fail_safe1",
    "fail_safe2",
    "fail_safe3",
    "M_L", "cmd_age",
)
"""Units: s, rad, rad/s, m, m/s, Pa, m, N, A, N m; modes as the DBC's raw values; ``cmd_age``: periods
since the last valid current command (0: one arrived for this tick)."""


class TruthWriter:
    """Append-only CSV of the plant's true state.

    Parameters
    ----------
    path : str or Path
        Output file (parent directories are created).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: TextIO = open(self.path, "w", newline="", buffering=1)  # noqa: SIM115 - closed in close()
        self._buf = io.StringIO()
        self._csv = csv.writer(self._buf)
        self._file.write(",".join(TRUTH_COLUMNS) + "\n")
        self._file.flush()
        self.rows = 0

    def write(
        self,
        tick: int,
        state: PlantState,
        current_A: np.ndarray,
        modes: np.ndarray,
        fail_safe: np.ndarray,
        command_age: int = 0,
    ) -> None:
        """One row: the state sampled at ``tick`` and the currents applied from it on."""
        row = [tick, repr(state.time_s), repr(state.theta_rad), repr(state.theta_dot_rad_s)]
        for arr in (
            state.position_m,
            state.velocity_m_s,
            state.load_pressure_Pa,
            state.spool_m,
            state.force_N,
            current_A,
        ):
            row += [repr(float(v)) for v in arr]
        row += [int(m) for m in modes] + [int(bool(f)) for f in fail_safe]
        row += [repr(state.external_torque_Nm), command_age]
        self._file.write(",".join(map(str, row)) + "\n")
        self._file.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
