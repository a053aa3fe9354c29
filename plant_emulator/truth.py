"""Truth output: the emulator's full state trajectory, every sample, SI units, as CSV.

Each row goes to the file at once (one unbuffered ``write``), so a killed emulator leaves
every row it wrote intact (at most the row being written is cut short).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
import numpy.typing as npt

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
    "M_L",
    "cmd_age",
)
"""Units: s, rad, rad/s, m, m/s, Pa, m, N, A, N m; modes as the DBC's raw values; ``cmd_age``: periods
since the last valid current command (0: one arrived for this tick)."""


_FLOAT64 = np.dtype(np.float64)


def _floats(values: npt.NDArray[Any] | Sequence[float]) -> list[float]:
    """``values`` as Python floats (for a float64 array that is one ``tolist``)."""
    if isinstance(values, np.ndarray) and values.dtype is _FLOAT64:
        floats: list[float] = values.tolist()
        return floats
    return [float(v) for v in values]


class TruthWriter:
    """Append-only CSV of the plant's true state.

    Every row goes to the file with one ``write`` system call (nothing is buffered in
    the process), so a killed emulator loses at most the row being written.

    Parameters
    ----------
    path : str or Path
        Output file (parent directories are created).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO = open(self.path, "wb", buffering=0)  # noqa: SIM115 - closed in close()
        self._put((",".join(TRUTH_COLUMNS) + "\n").encode("ascii"))
        self.rows = 0

    def _put(self, data: bytes) -> None:
        view = memoryview(data)
        while view:  # a raw write may take fewer bytes than given
            written = self._file.write(view)
            if not written:
                raise OSError(f"{self.path}: write made no progress")
            view = view[written:]

    def write(
        self,
        tick: int,
        state: PlantState,
        current_A: npt.NDArray[np.float64] | Sequence[float],
        modes: npt.NDArray[Any] | Sequence[int],
        fail_safe: npt.NDArray[np.bool_] | Sequence[bool],
        command_age: int = 0,
    ) -> None:
        """One row: the state sampled at ``tick`` and the currents applied from it on."""
        floats = [state.time_s, state.theta_rad, state.theta_dot_rad_s]
        floats += _floats(state.position_m)
        floats += _floats(state.velocity_m_s)
        floats += _floats(state.load_pressure_Pa)
        floats += _floats(state.spool_m)
        floats += _floats(state.force_N)
        floats += _floats(current_A)
        mode_list: Sequence[int] = modes.tolist() if isinstance(modes, np.ndarray) else modes
        flags: Sequence[bool] = fail_safe.tolist() if isinstance(fail_safe, np.ndarray) else fail_safe
        line = (
            f"{tick},{','.join(map(repr, map(float, floats)))},"
            f"{','.join([str(int(m)) for m in mode_list])},{','.join(['1' if f else '0' for f in flags])},"
            f"{state.external_torque_Nm!r},{command_age}\n"
        )
        self._put(line.encode("ascii"))
        self.rows += 1

    def write_sample(
        self,
        tick: int,
        time_s: float,
        state_and_force: npt.NDArray[np.float64],
        current_A: npt.NDArray[np.float64],
        modes: Sequence[int],
        fail_safe: npt.NDArray[np.bool_],
        external_torque_Nm: float,
        command_age: int = 0,
    ) -> None:
        """:meth:`write`'s row (the same text) from a node's sample: the state vector sampled at ``tick``
        (order ``hil.params.STATE_NAMES``) followed by its three attachment forces [N], 17 values."""
        floats = [time_s, *state_and_force.tolist(), *current_A.tolist()]
        flags = ",".join(["1" if f else "0" for f in fail_safe.tolist()])
        line = (
            f"{tick},{','.join(map(repr, floats))},{','.join([str(m) for m in modes])},{flags},"
            f"{float(external_torque_Nm)!r},{command_age}\n"
        )
        self._put(line.encode("ascii"))
        self.rows += 1

    def close(self) -> None:
        if not self._file.closed:
            self._file.close()
