"""Shared machinery of the PyTorch -> Flax importers: loading state dicts, strict key checking.

A converter is a list of :class:`Spec` (one per Flax leaf): which torch key(s) feed it, and how the
torch tensor(s) become the Flax array (transpose a Linear, reorder a conv kernel, stack the blocks of a
scan). :func:`convert_state_dict` applies the specs strictly: every missing, unexpected or mis-shaped
key is collected and reported in ONE :class:`ConversionError`. Arrays may be numpy arrays, torch tensors
or ``jax.ShapeDtypeStruct`` (shape-only: the whole conversion then runs abstractly via ``eval_shape``,
which is how a 2B state dict is checked without materialising it).
"""

from __future__ import annotations

import dataclasses
import re
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np


class ConversionError(ValueError):
    """Raised with the full list of missing / unexpected / mis-shaped keys."""


@dataclasses.dataclass(frozen=True)
class Spec:
    """One Flax leaf: ``path`` in the params tree, fed by ``keys`` through ``fn(xp, *arrays)``."""

    path: tuple[str, ...]
    keys: tuple[str, ...]
    fn: Callable[..., Any]
    stacked: bool = False  # True: keys are per-layer, results stacked on a new leading axis


# ------------------------------------------------------------------------------------------ transforms
def t_linear(xp, w):
    """torch Linear (out, in) -> Dense kernel (in, out)."""
    return xp.transpose(w, (1, 0))


def t_vector(xp, w):
    """bias / norm weight / Wan gamma (C, 1, 1[, 1]) -> (C,)."""
    return xp.reshape(w, (-1,))


def t_conv3d(xp, w):
    """Conv3d (O, I, kt, kh, kw) -> (kt, kh, kw, I, O)."""
    return xp.transpose(w, (2, 3, 4, 1, 0))


def t_conv2d_as_3d(xp, w):
    """Conv2d (O, I, kh, kw) -> (1, kh, kw, I, O) (a per-frame conv stored as a 3D kernel)."""
    return xp.transpose(w, (2, 3, 1, 0))[None]


def t_conv1x1_as_dense(xp, w):
    """Conv2d 1x1 (O, I, 1, 1) -> Dense kernel (I, O)."""
    return xp.transpose(xp.reshape(w, w.shape[:2]), (1, 0))


# -------------------------------------------------------------------------------------------- loading
def to_numpy(t: Any) -> Any:
    """torch tensor / numpy / ShapeDtypeStruct -> numpy float32 (ShapeDtypeStruct passes through)."""
    if isinstance(t, jax.ShapeDtypeStruct):
        return t
    if hasattr(t, "detach"):  # torch tensor (bf16 has no numpy dtype: go through fp32)
        import torch

        return t.detach().to(torch.float32).cpu().numpy()
    return np.asarray(t, dtype=np.float32)


def load_state_dict(path: str | Path) -> dict[str, Any]:
    """Load a flat state dict from ``.safetensors``, ``.pt``, ``.pth`` or ``.bin``.

    Nested checkpoints ``{"state_dict": ...}`` / ``{"model": ...}`` / ``{"ema": ...}`` are unwrapped.
    """
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"checkpoint file {path} does not exist")
    if path.suffix == ".safetensors":
        from safetensors.numpy import load_file

        try:
            return dict(load_file(str(path)))
        except TypeError:  # bf16 tensors: load through torch
            from safetensors.torch import load_file as load_torch

            return dict(load_torch(str(path)))
    if path.suffix in (".pt", ".pth", ".bin", ".ckpt"):
        import torch

        sd = torch.load(str(path), map_location="cpu", weights_only=True)
        for k in ("state_dict", "model", "ema"):
            if isinstance(sd, Mapping) and k in sd and isinstance(sd[k], Mapping):
                sd = sd[k]
        if not isinstance(sd, Mapping):
            raise ConversionError(f"{path}: expected a dict of tensors, got {type(sd).__name__}")
        return dict(sd)
    raise ConversionError(f"{path}: unknown checkpoint format {path.suffix!r}; use .safetensors, .pt or .pth")


# ------------------------------------------------------------------------------------------- applying
def _shape(a: Any) -> tuple[int, ...]:
    return tuple(int(s) for s in a.shape)


def _apply(spec: Spec, arrays: Sequence[Any]) -> Any:
    if any(isinstance(a, jax.ShapeDtypeStruct) for a in arrays):
        structs = [jax.ShapeDtypeStruct(_shape(a), jnp.float32) for a in arrays]

        def f(*xs):
            outs = [spec.fn(jnp, x) for x in xs] if spec.stacked else [spec.fn(jnp, *xs)]
            return jnp.stack(outs) if spec.stacked else outs[0]

        return jax.eval_shape(f, *structs)
    arrs = [to_numpy(a) for a in arrays]
    if spec.stacked:
        return np.stack([np.asarray(spec.fn(np, a), np.float32) for a in arrs])
    return np.asarray(spec.fn(np, *arrs), np.float32)


def flatten_tree(tree: Mapping, prefix: tuple[str, ...] = ()) -> dict[tuple[str, ...], Any]:
    out = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(flatten_tree(v, prefix + (k,)))
        else:
            out[prefix + (k,)] = v
    return out


def unflatten_tree(flat: Mapping[tuple[str, ...], Any]) -> dict:
    out: dict = {}
    for path, v in flat.items():
        d = out
        for k in path[:-1]:
            d = d.setdefault(k, {})
        d[path[-1]] = v
    return out


def convert_state_dict(
    state_dict: Mapping[str, Any],
    specs: Sequence[Spec],
    expected: Mapping[tuple[str, ...], tuple[int, ...]],
    *,
    what: str,
    ignore: Sequence[str] = (),
) -> dict:
    """Apply ``specs`` to ``state_dict`` and return the nested Flax params dict (no "params" wrapper).

    ``expected`` maps every Flax leaf path to its shape; ``ignore`` holds regexes of torch keys that are
    not parameters (buffers). Raises one :class:`ConversionError` listing all problems.
    """
    ign = [re.compile(p) for p in ignore]
    missing, misshaped, uncovered = [], [], []
    used: set[str] = set()
    out = {}
    spec_paths = {s.path for s in specs}
    for path in expected:
        if path not in spec_paths:
            uncovered.append("/".join(path))
    for s in specs:
        absent = [k for k in s.keys if k not in state_dict]
        used.update(k for k in s.keys if k in state_dict)
        if absent:
            missing.extend(absent)
            continue
        want = tuple(expected.get(s.path, ()))
        # check each source tensor against what its slot needs (per layer for stacked specs)
        per_key_want = want[1:] if s.stacked else want
        groups = [(k,) for k in s.keys] if s.stacked else [s.keys]
        bad = []
        for keys in groups:
            single = Spec(s.path, keys, s.fn)
            try:
                got = _shape(_apply(single, [jax.ShapeDtypeStruct(_shape(state_dict[k]), jnp.float32)
                                             for k in keys]))
            except Exception:  # noqa: BLE001 - a wrong-rank tensor makes the transform fail
                got = None
            if got != per_key_want:
                bad.append(f"{keys[0]} shape {_shape(state_dict[keys[0]])} cannot fill {'/'.join(s.path)} "
                           f"(needs {per_key_want}{' per layer' if s.stacked else ''})")
        if s.stacked and len(s.keys) != (want[0] if want else -1):
            bad.append(f"{s.keys[0]}: {len(s.keys)} layers for {'/'.join(s.path)} which has {want[:1]}")
        if bad:
            misshaped.extend(bad)
            continue
        out[s.path] = _apply(s, [state_dict[k] for k in s.keys])
    unexpected = sorted(k for k in state_dict if k not in used and not any(p.search(k) for p in ign))
    if missing or unexpected or misshaped or uncovered:
        lines = [f"cannot convert {what}:"]
        for title, items in (("missing keys", missing), ("unexpected keys", unexpected),
                             ("mis-shaped keys", misshaped), ("Flax params with no source", uncovered)):
            if items:
                lines.append(f"  {len(items)} {title}:")
                lines.extend(f"    {x}" for x in items)
        lines.append("  (check the layout/config: --layout diffusers|official and the preset must match the file)")
        raise ConversionError("\n".join(lines))
    return unflatten_tree(out)


def strip_prefix(state_dict: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """Drop ``prefix`` from every key that has it (keys without it are kept unchanged)."""
    n = len(prefix)
    return {(k[n:] if k.startswith(prefix) else k): v for k, v in state_dict.items()}
