"""One host->device copy per policy call: a request's arrays packed into a single uint8 buffer.

Each ``jax.device_put`` of a numpy array is its own transfer with a fixed cost (staging, a copy on the
transfer stream, an event), and a jitted call that receives numpy arrays makes one such transfer per
array. A chunk request has five small inputs (image, state, prompt id, embodiment id, key); packing them
on the host into one byte buffer and slicing / bitcasting it back on the device makes that one transfer.
The unpacking is exact (bit casts, no conversion) and runs inside the jitted program.

    layout = PackedLayout.of({"image": ((1, 224, 224, 3), np.uint8), "state": ((1, 64), np.float32)})
    buf = layout.pack({"image": img, "state": s})          # numpy uint8 (layout.nbytes,)
    arrays = layout.unpack(jnp.asarray(buf))                # inside jit: {"image": ..., "state": ...}
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping

import numpy as np

_ALIGN = 8  # every field starts on an 8-byte boundary (bit casts of 4- and 8-byte dtypes)


@dataclasses.dataclass(frozen=True)
class PackedLayout:
    """Static byte layout: ``fields`` = ((name, shape, dtype name, byte offset), ...); hashable, so it can
    key a compiled-program cache."""

    fields: tuple[tuple[str, tuple[int, ...], str, int], ...]
    nbytes: int

    @classmethod
    def of(cls, spec: Mapping[str, tuple[tuple[int, ...], object]]) -> PackedLayout:
        """``spec``: name -> (shape, dtype), in packing order."""
        fields, off = [], 0
        for name, (shape, dtype) in spec.items():
            dt = np.dtype(dtype)
            if dt.kind not in "uif" or dt.itemsize not in (1, 2, 4, 8):
                raise ValueError(f"packed field {name!r}: dtype {dt} is not a 1/2/4/8-byte int or float")
            shape = tuple(int(d) for d in shape)
            fields.append((name, shape, dt.name, off))
            off += -(-int(np.prod(shape, dtype=np.int64)) * dt.itemsize // _ALIGN) * _ALIGN
        return cls(tuple(fields), off)

    def pack(self, arrays: Mapping[str, np.ndarray]) -> np.ndarray:
        """Host arrays (exact shapes and dtypes of the layout) -> one uint8 buffer (nbytes,)."""
        return self.pack_into(np.zeros((self.nbytes,), np.uint8), arrays)

    def pack_into(self, buf: np.ndarray, arrays: Mapping[str, np.ndarray]) -> np.ndarray:
        """:meth:`pack` into an existing writable uint8 (nbytes,) buffer (e.g. a view of pinned memory);
        only the fields' bytes are written (the alignment padding keeps what it held). Returns ``buf``."""
        if buf.dtype != np.uint8 or buf.shape != (self.nbytes,):
            raise ValueError(f"pack_into needs a uint8[{self.nbytes}] buffer, got {buf.dtype}{list(buf.shape)}")
        for name, shape, dtype, off in self.fields:
            if name not in arrays:
                raise KeyError(f"packed layout field {name!r} missing from the arrays ({sorted(arrays)})")
            a = np.asarray(arrays[name])
            if a.shape != shape or a.dtype != np.dtype(dtype):
                raise ValueError(f"packed field {name!r} must be {dtype}{list(shape)}, got {a.dtype}{list(a.shape)}")
            raw = np.ascontiguousarray(a).reshape(-1).view(np.uint8)
            buf[off: off + raw.size] = raw
        return buf

    def unpack(self, buf):
        """uint8 (nbytes,) jax array -> {name: array} with the layout's shapes and dtypes (traceable)."""
        import jax
        import jax.numpy as jnp

        if tuple(buf.shape) != (self.nbytes,) or buf.dtype != jnp.uint8:
            raise ValueError(f"packed buffer must be uint8[{self.nbytes}], got {buf.dtype}{list(buf.shape)}")
        out = {}
        for name, shape, dtype, off in self.fields:
            dt = np.dtype(dtype)
            n = int(np.prod(shape, dtype=np.int64))
            raw = jax.lax.slice(buf, (off,), (off + n * dt.itemsize,))
            if dt.itemsize == 1:
                val = jax.lax.bitcast_convert_type(raw, dt) if dt != np.uint8 else raw
            else:
                val = jax.lax.bitcast_convert_type(raw.reshape(n, dt.itemsize), dt)
            out[name] = val.reshape(shape)
        return out
