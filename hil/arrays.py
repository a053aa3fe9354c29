"""The array types of the rig's signatures, named once: float64, int64 and bool numpy arrays.

Values inside are SI (see each function's docstring for the unit); these names only say the dtype.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

__all__ = ["BoolArray", "FloatArray", "IntArray"]
