"""The one input-checking helper of the core: shape and finiteness, naming the bad argument."""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from bpe_quadrotor_ros.errors import InputError

FloatArray = NDArray[np.float64]


def check_array(name: str, value: Any, shape: tuple[int | None, ...]) -> FloatArray:
    """Return ``value`` as a float64 array after checking its shape and that every entry is finite.

    Args:
        name: the argument's name, used in the error message.
        value: anything ``np.asarray`` accepts.
        shape: expected shape; ``None`` in a position accepts any length there.

    Raises:
        InputError: wrong shape, not numeric, or a NaN/inf entry.
    """
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: not a numeric array ({exc})") from None
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"
        raise InputError(f"{name}: expected shape {want}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"{name}: contains a non-finite value (NaN or inf)")
    return arr


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as a float after checking it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not a number ({value!r})") from None
    if not np.isfinite(v) or v <= 0.0:
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")
    return v
