"""The one input-checking helper of the core: shape and finiteness, naming the bad argument."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

from bpe_quadrotor_ros.errors import InputError

FloatArray = NDArray[np.float64]

_FLOAT64 = np.dtype(np.float64)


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


def check_floats(name: str, value: Any, shape: tuple[int | None, ...]) -> Any:
    """:func:`check_array`, returning plain floats (``tolist()``: a float, or nested lists) for per-tick float math.

    Same checks, same errors. A float64 ndarray of the right shape, 0 to 2 dimensions, takes a cheap path: a sum of
    finite numbers can only be non-finite by overflow, so a finite sum of the rows proves every entry finite without
    a numpy call; anything else (another type, a non-finite or overflowing sum) goes through :func:`check_array`.

    Args:
        name: the argument's name, used in the error message.
        value: anything ``np.asarray`` accepts.
        shape: expected shape; ``None`` in a position accepts any length there.

    Raises:
        InputError: wrong shape, not numeric, or a NaN/inf entry.
    """
    # ``is``: the native float64 descriptor is a singleton; any other dtype object just takes the full path.
    if type(value) is np.ndarray and value.dtype is _FLOAT64:
        vs = value.shape
        nd = len(vs)
        same = vs == shape or (nd == len(shape) and all(s is None or s == a for s, a in zip(shape, vs, strict=True)))
        if nd <= 2 and same:
            out = value.tolist()
            total = out if nd == 0 else sum(out) if nd == 1 else sum(map(sum, out))
            if math.isfinite(total):
                return out
    return check_array(name, value, shape).tolist()


def check_positive(name: str, value: float) -> float:
    """Return ``value`` as a float after checking it is finite and > 0."""
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: not a number ({value!r})") from None
    if not math.isfinite(v) or v <= 0.0:
        raise InputError(f"{name}: must be a finite number > 0, got {value!r}")
    return v
