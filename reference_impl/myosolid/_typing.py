"""Array type aliases used in annotations across the package."""

from __future__ import annotations

from typing import Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["ArrayLike", "FloatArray", "IntArray", "Triple"]

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
Triple = Union[Sequence[int], tuple[int, int, int]]
