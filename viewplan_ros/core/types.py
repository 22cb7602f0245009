"""The package's array type, defined once: a numpy array of float64 (positions, states,
covariances, images in floating point)."""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
from numpy.typing import NDArray

FloatArray: TypeAlias = NDArray[np.float64]
