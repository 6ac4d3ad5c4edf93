"""msgpack with numpy arrays, byte-compatible with openpi's ``openpi_client.msgpack_numpy``.

Wire format (no pickle, ever):
  * ``np.ndarray`` -> map ``{b"__ndarray__": True, b"data": raw C-order bytes, b"dtype": dtype.str,
    b"shape": [d0, d1, ...]}``
  * numpy scalar   -> map ``{b"__npgeneric__": True, b"data": value.item(), b"dtype": dtype.str}``
  * object / void / complex dtypes are rejected.

Unlike openpi's decoder this one validates what it decodes (dtype whitelist, non-negative shape,
``prod(shape) * itemsize == len(data)``) and raises :class:`DecodeError`, so a malformed message from one
client becomes an error reply instead of an exception deep inside the server. Only numpy and msgpack are
imported: robot computers use this module without JAX.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import msgpack
import numpy as np

# dtype kinds that may travel: bool, signed/unsigned int, float. (openpi rejects V, O, c.)
_ALLOWED_KINDS = frozenset("biuf")


class DecodeError(ValueError):
    """A message is not valid msgpack-numpy (bad bytes, bad array header, forbidden dtype)."""


def pack_array(obj: Any) -> Any:
    """msgpack ``default`` hook: numpy arrays/scalars -> openpi's ndarray/npgeneric maps."""
    if isinstance(obj, np.ndarray | np.generic) and obj.dtype.kind in ("V", "O", "c"):
        raise ValueError(f"unsupported dtype for msgpack-numpy: {obj.dtype}")
    if isinstance(obj, np.ndarray):
        arr = np.ascontiguousarray(obj)
        return {b"__ndarray__": True, b"data": arr.tobytes(), b"dtype": arr.dtype.str, b"shape": arr.shape}
    if isinstance(obj, np.generic):
        return {b"__npgeneric__": True, b"data": obj.item(), b"dtype": obj.dtype.str}
    # jax arrays (and anything else with __array__) are sent as numpy arrays.
    if hasattr(obj, "__array__") and hasattr(obj, "dtype") and hasattr(obj, "shape"):
        return pack_array(np.asarray(obj))
    return obj


def _dtype(raw: Any) -> np.dtype:
    if isinstance(raw, bytes):
        raw = raw.decode("ascii", "replace")
    if not isinstance(raw, str):
        raise DecodeError(f"array dtype must be a string, got {type(raw).__name__}")
    try:
        dt = np.dtype(raw)
    except TypeError as e:
        raise DecodeError(f"unknown array dtype {raw!r}") from e
    if dt.kind not in _ALLOWED_KINDS:
        raise DecodeError(f"array dtype {raw!r} is not allowed (bool, int, uint, float only)")
    return dt


def unpack_array(obj: dict) -> Any:
    """msgpack ``object_hook``: openpi's ndarray/npgeneric maps -> numpy (validated)."""
    if b"__ndarray__" in obj:
        try:
            data, raw_dtype, shape = obj[b"data"], obj[b"dtype"], obj[b"shape"]
        except KeyError as e:
            raise DecodeError(f"ndarray map is missing key {e.args[0]!r}") from None
        dt = _dtype(raw_dtype)
        if not isinstance(data, bytes | bytearray):
            raise DecodeError("ndarray 'data' must be bytes")
        if not isinstance(shape, list | tuple) or not all(isinstance(d, int) and d >= 0 for d in shape):
            raise DecodeError(f"ndarray 'shape' must be a list of non-negative ints, got {shape!r}")
        if math.prod(shape) * dt.itemsize != len(data):
            raise DecodeError(
                f"ndarray data has {len(data)} bytes but shape {tuple(shape)} x {dt} needs "
                f"{math.prod(shape) * dt.itemsize}"
            )
        return np.frombuffer(data, dtype=dt).reshape(shape)
    if b"__npgeneric__" in obj:
        dt = _dtype(obj.get(b"dtype"))
        try:
            return dt.type(obj[b"data"])
        except (KeyError, TypeError, ValueError, OverflowError) as e:
            raise DecodeError(f"bad numpy scalar: {e}") from None
    return obj


Packer = functools.partial(msgpack.Packer, default=pack_array)
packb = functools.partial(msgpack.packb, default=pack_array)


def unpackb(data: bytes) -> Any:
    """Decode one message; every failure is a :class:`DecodeError`."""
    try:
        return msgpack.unpackb(data, object_hook=unpack_array)
    except DecodeError:
        raise
    except Exception as e:  # msgpack raises several unrelated exception types on garbage
        raise DecodeError(f"not a valid msgpack message: {type(e).__name__}: {e}") from None
