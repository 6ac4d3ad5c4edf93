"""Chunk execution on the robot side: run k of the H predicted steps, optional temporal ensembling.

numpy only (used next to :class:`wam_jax.serving.client.WebsocketClientPolicy` on a robot computer, and
by :class:`wam_jax.policy.Policy` in-process).

:class:`ChunkExecutor` wraps any ``infer(obs) -> {"actions": (H, D)}`` callable:
  * ``exec_steps = k``: query the policy, execute steps 0..k-1 of the chunk open-loop, re-query
    (DiT4DiT's RoboCasa setting is 12 of 16; MotionWAM's G1 deployment re-plans every chunk);
  * ``ensemble = "exp"``: ACT-style temporal ensembling. Every chunk predicted so far that covers the
    current step contributes its action for that step, weighted ``exp(-m * i)`` with ``i = 0`` for the
    OLDEST prediction (ACT's convention: older predictions dominate, which smooths; ``m`` = ``ensemble_m``).
    Combine with ``exec_steps = 1`` to query every step, as ACT does.
  * ``quantize_tokens``: after ensembling, the 64 motion-token values are snapped back to the FSQ grid
    (an average of grid points is generally not on the grid; the controller expects grid values).
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from typing import Any

import numpy as np

from wam_jax import motion_tokens as mt


def ensemble_weights(num: int, m: float) -> np.ndarray:
    """Normalised ACT weights for ``num`` predictions of one step, oldest first: ``exp(-m i) / sum``."""
    if num < 1:
        raise ValueError("need at least one prediction to ensemble")
    w = np.exp(-m * np.arange(num, dtype=np.float64))
    return (w / w.sum()).astype(np.float32)


class ChunkExecutor:
    """Turn a chunk policy into a per-control-step policy.

    Args:
      infer: ``obs -> dict`` with ``"actions"`` (H, D) (a :class:`~wam_jax.policy.Policy`'s ``infer`` or a
        WebSocket client's ``infer``).
      exec_steps: control steps executed from each chunk before re-querying (1 <= k <= H).
      ensemble: ``None`` or ``"exp"`` (temporal ensembling, see module docstring).
      ensemble_m: decay of the ensembling weights.
      quantize_tokens: snap ensembled motion-token values (first 64 dims) to the FSQ grid.
    """

    def __init__(self, infer: Callable[[dict], dict], exec_steps: int, *, ensemble: str | None = None,
                 ensemble_m: float = 0.01, quantize_tokens: bool = True):
        if exec_steps < 1:
            raise ValueError(f"exec_steps must be >= 1, got {exec_steps}")
        if ensemble not in (None, "exp"):
            raise ValueError(f"ensemble must be None or 'exp', got {ensemble!r}")
        self.infer = infer
        self.exec_steps = exec_steps
        self.ensemble = ensemble
        self.ensemble_m = ensemble_m
        self.quantize_tokens = quantize_tokens
        self.reset()

    def reset(self) -> None:
        """Forget all chunks (call at episode start)."""
        self.t = 0
        self._since_query = None
        # (start time, chunk (H, D)) of every chunk that may still cover a future step, oldest first
        self._chunks: collections.deque[tuple[int, np.ndarray]] = collections.deque()
        self.last_reply: dict[str, Any] | None = None
        self.num_queries = 0

    def _query(self, obs: dict) -> None:
        reply = self.infer(obs)
        chunk = np.asarray(reply["actions"], dtype=np.float32)
        if chunk.ndim != 2:
            raise ValueError(f"policy returned actions of shape {chunk.shape}; expected (H, D)")
        if self.exec_steps > chunk.shape[0]:
            raise ValueError(f"exec_steps={self.exec_steps} exceeds the chunk horizon {chunk.shape[0]}")
        self._chunks.append((self.t, chunk))
        self.last_reply = reply
        self.num_queries += 1
        self._since_query = 0

    def step(self, obs: dict) -> np.ndarray:
        """Return the action (D,) for the current control step; queries the policy when due."""
        if self._since_query is None or self._since_query >= self.exec_steps:
            self._query(obs)
        # drop chunks that no longer cover t
        while self._chunks and self.t - self._chunks[0][0] >= self._chunks[0][1].shape[0]:
            self._chunks.popleft()
        if self.ensemble is None:
            start, chunk = self._chunks[-1]
            action = chunk[self.t - start]
        else:
            preds = np.stack([c[self.t - s] for s, c in self._chunks])
            w = ensemble_weights(len(preds), self.ensemble_m)
            action = (w[:, None] * preds).sum(0)
            if self.quantize_tokens and action.shape[-1] >= mt.TOKEN_VALUES:
                action = action.copy()
                action[mt.TOKEN_SLICE] = mt.quantize(action[mt.TOKEN_SLICE])
        self.t += 1
        self._since_query += 1
        return action
