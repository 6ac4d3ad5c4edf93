"""SONIC-shaped whole-body motion tokens: FSQ codec, the 66-d action layout, and a finite vocabulary.

A motion token is 2 tokens x 32 FSQ dims; each dim takes one of 32 levels on the grid ``k / 16`` with
``k in [-16, 15]`` (SONIC's quantiser; the paper writes the set as {-1, -15/16, ..., 1}). The policy's
66-d action (per step of the H-step chunk) is

    [ token 0 dims 0..31 | token 1 dims 0..31 | left gripper | right gripper ]   (64 + 2 = 66)

The paper's Stage-3 alternative layout keeps the continuous channels and one scalar slot holding a token
*index* ``k in {0..K-1}``; 32^64 codes cannot be indexed directly, so the index goes through a finite
:class:`MotionVocab` of K codes built from the training data and stored with the checkpoint. In the
action vector the slot holds ``2 k / (K - 1) - 1`` (the min-max normalisation of k to [-1, 1]); a
regressed value is mapped back by nearest-neighbour rounding.

numpy and jax.numpy inputs both work for the elementwise functions (they use the array's namespace).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

NUM_TOKENS = 2
TOKEN_DIM = 32
NUM_LEVELS = 32
LEVEL_SCALE = 16  # grid k / 16
K_MIN, K_MAX = -16, 15
TOKEN_VALUES = NUM_TOKENS * TOKEN_DIM  # 64
GRIPPER_DIMS = 2
ACTION_DIM = TOKEN_VALUES + GRIPPER_DIMS  # 66
TOKEN_SLICE = slice(0, TOKEN_VALUES)
GRIPPER_SLICE = slice(TOKEN_VALUES, ACTION_DIM)


def _xp(x):
    """numpy for numpy inputs, jax.numpy for jax arrays (keeps this module importable without jax)."""
    if isinstance(x, np.ndarray | np.generic | float | int | list | tuple):
        return np
    import jax.numpy as jnp

    return jnp


# --------------------------------------------------------------------------------------------- FSQ
def fsq_levels() -> np.ndarray:
    """The 32 per-dim levels ``k / 16`` for ``k = -16..15`` (float32, ascending)."""
    return np.arange(K_MIN, K_MAX + 1, dtype=np.float32) / LEVEL_SCALE


def values_to_codes(x):
    """Continuous values -> nearest integer level ``k in [-16, 15]`` (int32, same shape).

    Out-of-range values saturate to the end levels (a prediction of 1.0 becomes 15/16, the grid's top).
    """
    xp = _xp(x)
    return xp.clip(xp.round(xp.asarray(x, dtype=xp.float32) * LEVEL_SCALE), K_MIN, K_MAX).astype(xp.int32)


def codes_to_values(k):
    """Integer levels -> grid values ``k / 16`` (float32). Raises on numpy codes outside [-16, 15]."""
    xp = _xp(k)
    if xp is np:
        k = np.asarray(k)
        if k.size and (k.min() < K_MIN or k.max() > K_MAX):
            raise ValueError(f"FSQ codes must lie in [{K_MIN}, {K_MAX}], got range [{k.min()}, {k.max()}]")
    return xp.asarray(k, dtype=xp.float32) / LEVEL_SCALE


def quantize(x):
    """Round continuous token values to the nearest FSQ grid point (same shape, float32)."""
    return codes_to_values(values_to_codes(x))


# ------------------------------------------------------------------------------------- 66-d layout
def split_action(action):
    """(..., 66) -> (tokens (..., 2, 32), grippers (..., 2))."""
    if action.shape[-1] != ACTION_DIM:
        raise ValueError(f"motion action must have last dim {ACTION_DIM} (64 token values + 2 grippers), "
                         f"got shape {tuple(action.shape)}")
    tokens = action[..., TOKEN_SLICE].reshape(action.shape[:-1] + (NUM_TOKENS, TOKEN_DIM))
    return tokens, action[..., GRIPPER_SLICE]


def join_action(tokens, grippers):
    """Inverse of :func:`split_action`: (..., 2, 32) + (..., 2) -> (..., 66)."""
    xp = _xp(tokens)
    if tuple(tokens.shape[-2:]) != (NUM_TOKENS, TOKEN_DIM) or grippers.shape[-1] != GRIPPER_DIMS:
        raise ValueError(f"expected tokens (..., {NUM_TOKENS}, {TOKEN_DIM}) and grippers (..., {GRIPPER_DIMS}), "
                         f"got {tuple(tokens.shape)} and {tuple(grippers.shape)}")
    flat = tokens.reshape(tokens.shape[:-2] + (TOKEN_VALUES,))
    return xp.concatenate([flat, grippers.astype(flat.dtype)], axis=-1)


def round_action(action):
    """Snap the 64 token values of a (..., 66) action to the FSQ grid; grippers pass through."""
    xp = _xp(action)
    tok = quantize(action[..., TOKEN_SLICE])
    return xp.concatenate([tok.astype(action.dtype), action[..., GRIPPER_SLICE]], axis=-1)


def action_mask(horizon: int | None = None, *, tokens: bool = True, grippers: bool = True,
                action_dim: int = ACTION_DIM) -> np.ndarray:
    """Boolean validity mask of the motion layout padded to ``action_dim``: (action_dim,) or (H, action_dim)."""
    if action_dim < ACTION_DIM:
        raise ValueError(f"action_dim {action_dim} is smaller than the motion layout's {ACTION_DIM}")
    m = np.zeros((action_dim,), bool)
    m[TOKEN_SLICE] = tokens
    m[GRIPPER_SLICE] = grippers
    return m if horizon is None else np.broadcast_to(m, (horizon, action_dim)).copy()


# -------------------------------------------------------------------------------------- vocabulary
@dataclass(frozen=True)
class MotionVocab:
    """A finite table of K motion-token codes; index <-> code.

    ``codes``: (K, 64) int8 FSQ levels in [-16, 15] (both tokens of one step, flattened), ordered by
    decreasing frequency in the data it was built from; ``counts``: (K,) occurrences.
    """

    codes: np.ndarray
    counts: np.ndarray

    def __post_init__(self):
        if self.codes.ndim != 2 or self.codes.shape[1] != TOKEN_VALUES:
            raise ValueError(f"MotionVocab codes must be (K, {TOKEN_VALUES}), got {self.codes.shape}")
        if len(self.counts) != len(self.codes):
            raise ValueError("MotionVocab counts and codes have different lengths")
        keys = {c.tobytes() for c in self.codes.astype(np.int8)}
        if len(keys) != len(self.codes):
            raise ValueError("MotionVocab codes contain duplicates")

    @property
    def size(self) -> int:
        return int(self.codes.shape[0])

    @classmethod
    def build(cls, tokens: np.ndarray, max_size: int | None = None) -> MotionVocab:
        """Vocabulary of the distinct codes in ``tokens`` ((N, 64) or (..., 2, 32) values or int levels).

        Float inputs are snapped to the grid first. With ``max_size`` only the most frequent codes are
        kept (ties broken by code order, so the result is deterministic); others then map to their
        nearest kept code in :meth:`encode`.
        """
        tokens = np.asarray(tokens)
        flat = tokens.reshape(-1, TOKEN_VALUES) if tokens.size else np.zeros((0, TOKEN_VALUES))
        if flat.shape[0] == 0:
            raise ValueError("cannot build a MotionVocab from zero tokens")
        codes = flat.astype(np.int32) if np.issubdtype(flat.dtype, np.integer) else values_to_codes(flat)
        if codes.min() < K_MIN or codes.max() > K_MAX:
            raise ValueError(f"motion-token levels must lie in [{K_MIN}, {K_MAX}]")
        uniq, counts = np.unique(codes.astype(np.int8), axis=0, return_counts=True)
        order = np.lexsort((np.arange(len(uniq)), -counts))  # by count desc, then code order
        uniq, counts = uniq[order], counts[order]
        if max_size is not None:
            if max_size < 1:
                raise ValueError(f"max_size must be >= 1, got {max_size}")
            uniq, counts = uniq[:max_size], counts[:max_size]
        return cls(codes=uniq.astype(np.int8), counts=counts.astype(np.int64))

    # index <-> code ----------------------------------------------------------------------------
    def decode(self, index) -> np.ndarray:
        """Indices (...,) int -> token values (..., 2, 32) float32 on the FSQ grid."""
        index = np.asarray(index)
        if index.size and (index.min() < 0 or index.max() >= self.size):
            raise ValueError(f"motion-token index out of range [0, {self.size}): got [{index.min()}, {index.max()}]")
        return codes_to_values(self.codes[index].astype(np.int32)).reshape(index.shape + (NUM_TOKENS, TOKEN_DIM))

    def encode(self, tokens: np.ndarray, exact: bool = False) -> np.ndarray:
        """Token values (..., 2, 32) or (..., 64) -> indices (...,) int32 of the nearest code (L2 on levels).

        ``exact=True`` raises for a token that is not in the vocabulary instead of taking the nearest.
        """
        tokens = np.asarray(tokens)
        lead = tokens.shape[:-2] if tokens.shape[-2:] == (NUM_TOKENS, TOKEN_DIM) else tokens.shape[:-1]
        codes = tokens.reshape(-1, TOKEN_VALUES)
        codes = codes.astype(np.int32) if np.issubdtype(codes.dtype, np.integer) else values_to_codes(codes)
        table = self.codes.astype(np.int32)
        d2 = (np.square(codes).sum(1)[:, None] - 2 * codes @ table.T + np.square(table).sum(1)[None, :])
        idx = np.argmin(d2, axis=1).astype(np.int32)
        if exact and np.any(d2[np.arange(len(idx)), idx] != 0):
            raise KeyError("a motion token is not in the vocabulary (encode(..., exact=False) maps to nearest)")
        return idx.reshape(lead)

    # slot value <-> index (the paper's single scalar slot) ----------------------------------------
    def index_to_slot(self, index):
        """Index k -> normalised slot value ``2 k / (K - 1) - 1`` in [-1, 1] (K = 1 maps to 0)."""
        xp = _xp(index)
        k = xp.asarray(index, dtype=xp.float32)
        return k * 0.0 if self.size == 1 else 2.0 * k / (self.size - 1) - 1.0

    def slot_to_index(self, slot):
        """Regressed slot value -> nearest index in {0..K-1} (int32)."""
        xp = _xp(slot)
        k = xp.round((xp.asarray(slot, dtype=xp.float32) + 1.0) * 0.5 * (self.size - 1))
        return xp.clip(k, 0, self.size - 1).astype(xp.int32)

    # persistence -----------------------------------------------------------------------------------
    def save(self, directory: str | Path) -> Path:
        """Write ``motion_vocab.json`` (metadata + codes as lists, human-readable) and ``motion_vocab.npy``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        meta = {"format": "wam_jax.motion_vocab/v1", "size": self.size, "num_tokens": NUM_TOKENS,
                "token_dim": TOKEN_DIM, "levels": NUM_LEVELS, "grid": f"k/{LEVEL_SCALE}, k in [{K_MIN},{K_MAX}]",
                "counts": self.counts.tolist(), "codes": self.codes.astype(int).tolist()}
        (d / "motion_vocab.json").write_text(json.dumps(meta))
        np.save(d / "motion_vocab.npy", self.codes.astype(np.int8))
        return d

    @classmethod
    def load(cls, directory: str | Path) -> MotionVocab:
        d = Path(directory)
        jf = d / "motion_vocab.json"
        if not jf.exists():
            raise FileNotFoundError(f"no motion vocabulary at {jf}; build one with MotionVocab.build(...).save(dir)")
        meta = json.loads(jf.read_text())
        if meta.get("format") != "wam_jax.motion_vocab/v1":
            raise ValueError(f"{jf}: unknown motion vocabulary format {meta.get('format')!r}")
        npy = d / "motion_vocab.npy"
        codes = np.load(npy) if npy.exists() else np.asarray(meta["codes"], np.int8)
        if not np.array_equal(codes.astype(int), np.asarray(meta["codes"], int)):
            raise ValueError(f"{d}: motion_vocab.npy and motion_vocab.json disagree; re-save the vocabulary")
        return cls(codes=codes.astype(np.int8), counts=np.asarray(meta["counts"], np.int64))


# ----------------------------------------------------------------------- index-slot alternative layout
def to_index_layout(action: np.ndarray, vocab: MotionVocab, action_dim: int = ACTION_DIM) -> tuple[np.ndarray, np.ndarray]:
    """(..., 66) token layout -> (index layout padded to ``action_dim``, its mask).

    Index layout: ``[slot, grippers (2), zero padding]``; the slot holds the vocabulary index of the
    step's token (nearest code) normalised to [-1, 1].
    """
    tokens, grip = split_action(np.asarray(action))
    idx = vocab.encode(tokens)
    out = np.zeros(action.shape[:-1] + (action_dim,), np.float32)
    out[..., 0] = vocab.index_to_slot(idx)
    out[..., 1:1 + GRIPPER_DIMS] = grip
    mask = np.zeros((action_dim,), bool)
    mask[:1 + GRIPPER_DIMS] = True
    return out, np.broadcast_to(mask, out.shape).copy()


def from_index_layout(action: np.ndarray, vocab: MotionVocab) -> np.ndarray:
    """Index layout (..., D) -> (..., 66) token layout, rounding the slot to the nearest index."""
    action = np.asarray(action)
    idx = vocab.slot_to_index(action[..., 0])
    return join_action(vocab.decode(idx), action[..., 1:1 + GRIPPER_DIMS].astype(np.float32))
