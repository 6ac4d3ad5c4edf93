"""The train state: one pytree holding everything a step reads and writes.

``TrainState`` fields (all jax arrays, sharded by ``sharding.py``):
  * ``step``      int32 scalar, number of optimizer updates applied so far.
  * ``params``    the full unboxed param tree ``{"video", "vae", "text", "motion"}``, fp32 master weights
                  (frozen groups included, so a checkpoint is self-contained for inference).
  * ``opt_state`` optax state from ``optim.make_optimizer`` (no entries for frozen groups).
  * ``ema``       EMA of the trainable groups (``{}`` when EMA is off).
  * ``rng``       uint32[2] base PRNG key of the run; step ``s`` uses ``fold_in(rng, s)`` so resumes replay
                  the same randomness.
"""

from __future__ import annotations

from typing import Any

import flax.struct
import jax
import jax.numpy as jnp


@flax.struct.dataclass
class TrainState:
    step: jax.Array
    params: Any
    opt_state: Any
    ema: Any
    rng: jax.Array

    def trainable(self, groups: tuple[str, ...]) -> dict:
        return {k: self.params[k] for k in groups if k in self.params}


def create(params, tx, rng, *, ema_groups: tuple[str, ...] = ()) -> TrainState:
    """Fresh state (step 0); ``ema_groups`` non-empty turns EMA on for those top-level groups."""
    ema = {k: jax.tree.map(lambda p: p.astype(jnp.float32), params[k]) for k in ema_groups if k in params}
    return TrainState(step=jnp.zeros((), jnp.int32), params=params, opt_state=tx.init(params), ema=ema,
                      rng=jnp.asarray(rng, jnp.uint32))


def step_rng(state: TrainState) -> jax.Array:
    """The step's key: ``fold_in(base, step)`` (resume-safe)."""
    return jax.random.fold_in(state.rng, state.step)


def num_params(tree) -> int:
    return int(sum(x.size for x in jax.tree.leaves(tree)))
