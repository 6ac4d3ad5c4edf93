"""Pure train steps for the three stages, built from shared pieces.

``make_train_step(model, cfg, stage, tx, schedules)`` returns ``step(state, batch, rng) -> (state, metrics)``:

  1. split the params into trainable groups (``optim.trainable_groups(stage)``) and frozen ones;
  2. value-and-grad of ``MotionWAM.loss(batch, prompt_rows, stage, rng, repeats)`` w.r.t. the trainable
     groups only (frozen VAE/text get no backward pass), optionally over ``grad_accum`` micro-batches
     with a ``lax.scan`` (fp32 gradient sum, mean at the end);
  3. optax update on the full tree (frozen groups: zero updates, no state), EMA, step + 1;
  4. a non-finite loss or gradient leaves the state UNCHANGED and reports ``finite = 0`` so the loop can
     stop with the step and batch index before anything poisoned is checkpointed.

Stage differences are only data: stage 1 = video FM loss (repeats 1), stage 2 = motion + video loss with
``repeated_diffusion_steps`` 8, stage 3 = the same loss with 4 (config ``train.stageN``).

Precision: params and optimizer state fp32 (master weights); the model computes in
``cfg.model.compute_dtype`` (bf16 at full size) and returns an fp32 loss, so gradients are fp32.

``jit_train_step`` wraps the step in ``jax.jit`` with explicit in/out shardings and donated state; its
jitted function takes the prompt table as a fourth (replicated) argument and gathers
``prompt_rows = table[batch["prompt_id"]]`` on device.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

import jax
import jax.numpy as jnp
import optax
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from wam_jax.configs import Config
from wam_jax.train import optim, sharding
from wam_jax.train.state import TrainState

# L2 norm over a pytree: ``optax.tree.norm`` where this optax has it (``optax.global_norm`` is deprecated
# there; the same number)
tree_l2_norm = optax.tree.norm if hasattr(getattr(optax, "tree", None), "norm") else optax.global_norm

PROMPT_ROWS = "prompt_rows"


def repeats_for(cfg: Config, stage: int) -> int:
    return 1 if stage == 1 else int(cfg.train.stage(stage).repeated_diffusion_steps)


def make_loss_fn(model, stage: int, repeats: int, *, deterministic: bool = False) -> Callable:
    """``loss_fn(params, batch, prompt_rows, rng) -> (loss, metrics)`` through ``MotionWAM.loss``."""

    def loss_fn(params, batch, prompt_rows, rng):
        k_loss, k_drop, k_noise = jax.random.split(rng, 3)
        model_batch = {k: v for k, v in batch.items() if k != PROMPT_ROWS}
        loss, metrics = model.apply(
            {"params": params}, model_batch, prompt_rows, stage, k_loss, repeats, deterministic,
            method="loss", rngs={"dropout": k_drop, "noise": k_noise},
        )
        return loss.astype(jnp.float32), metrics

    return loss_fn


def _microbatches(batch: Mapping[str, jax.Array], n: int, mesh: Mesh | None) -> dict:
    """(B, ...) -> (n, B/n, ...) taking every n-th row, so each device keeps its own rows in every
    micro-batch (a contiguous reshape would move rows across the data-parallel axis)."""
    out = {}
    for k, v in batch.items():
        b = v.shape[0]
        if b % n:
            raise ValueError(f"batch key {k!r}: batch {b} not divisible by train.grad_accum={n}")
        m = v.reshape(b // n, n, *v.shape[1:]).swapaxes(0, 1)
        if mesh is not None and mesh.size > 1:
            m = jax.lax.with_sharding_constraint(
                m, NamedSharding(mesh, P(None, sharding.BATCH_AXES, *([None] * (v.ndim - 1)))))
        out[k] = m
    return out


def make_train_step(model, cfg: Config, stage: int, tx: optax.GradientTransformation,
                    schedules: Mapping[str, Callable] | None = None, *, mesh: Mesh | None = None) -> Callable:
    """The pure step for ``stage``: ``step(state, batch, rng) -> (state, metrics)``.

    ``batch`` must hold ``prompt_rows`` (the gathered prompt-table rows) next to the data keys.
    Metrics (fp32 scalars): ``loss``, the model's own metrics, ``grad_norm``, ``lr_<group>``, ``finite``.
    """
    groups = optim.trainable_groups(stage)
    repeats = repeats_for(cfg, stage)
    accum = int(cfg.train.grad_accum)
    if accum < 1:
        raise ValueError(f"train.grad_accum must be >= 1, got {accum}")
    ema_decay = float(cfg.train.ema_decay)
    loss_fn = make_loss_fn(model, stage, repeats)

    def split(params):
        return ({k: v for k, v in params.items() if k in groups},
                {k: v for k, v in params.items() if k not in groups})

    def grads_of(trainable, frozen, batch, rng):
        def f(tr):
            return loss_fn({**frozen, **tr}, batch, batch[PROMPT_ROWS], rng)

        (loss, metrics), grads = jax.value_and_grad(f, has_aux=True)(trainable)
        return loss, metrics, grads

    def step(state: TrainState, batch: Mapping[str, jax.Array], rng: jax.Array):
        trainable, frozen = split(state.params)
        if accum == 1:
            loss, metrics, grads = grads_of(trainable, frozen, batch, rng)
        else:
            micro = _microbatches(batch, accum, mesh)
            zeros = jax.tree.map(lambda p: jnp.zeros(p.shape, jnp.float32), trainable)

            def body(carry, xs):
                g_sum, l_sum, m_sum = carry
                mb, i = xs
                loss_i, m_i, g_i = grads_of(trainable, frozen, mb, jax.random.fold_in(rng, i))
                g_sum = jax.tree.map(lambda a, b: a + b.astype(jnp.float32), g_sum, g_i)
                m_sum = jax.tree.map(lambda a, b: a + jnp.asarray(b, jnp.float32), m_sum, m_i)
                return (g_sum, l_sum + loss_i, m_sum), None

            m_shape = jax.eval_shape(lambda: grads_of(trainable, frozen, jax.tree.map(lambda x: x[0], micro),
                                                      rng)[1])
            m0 = jax.tree.map(lambda s: jnp.zeros(s.shape, jnp.float32), m_shape)
            (g_sum, l_sum, m_sum), _ = jax.lax.scan(body, (zeros, jnp.zeros((), jnp.float32), m0),
                                                    (micro, jnp.arange(accum)))
            grads = jax.tree.map(lambda g: g / accum, g_sum)
            loss = l_sum / accum
            metrics = jax.tree.map(lambda m: m / accum, m_sum)

        grad_norm = tree_l2_norm(grads)
        finite = jnp.isfinite(loss) & jnp.isfinite(grad_norm)
        full_grads = {**grads, **jax.tree.map(jnp.zeros_like, frozen)}
        updates, new_opt = tx.update(full_grads, state.opt_state, state.params)
        new_trainable = optax.apply_updates(trainable, {k: updates[k] for k in trainable})
        new_ema = state.ema
        if ema_decay > 0 and state.ema:
            new_ema = optim.ema_update(state.ema, {k: new_trainable[k] for k in state.ema}, ema_decay)
        new_state = state.replace(step=state.step + 1, params={**frozen, **new_trainable},
                                  opt_state=new_opt, ema=new_ema)
        # Keep the old state on a non-finite step: nothing poisoned can be saved or trained on.
        new_state = jax.tree.map(lambda n, o: jnp.where(finite, n, o), new_state, state)

        out = {"loss": loss, "grad_norm": grad_norm, "finite": finite.astype(jnp.float32)}
        for k, v in metrics.items():
            if k not in out:
                out[k] = jnp.asarray(v, jnp.float32)
        for g, sched in (schedules or {}).items():
            out[f"lr_{g}"] = jnp.asarray(sched(state.step), jnp.float32)
        return new_state, out

    return step


def gather_prompt_rows(table: jax.Array, prompt_id: jax.Array) -> jax.Array:
    """``table[prompt_id]`` on device; out-of-range ids are a data bug, clamp is not silently applied
    on host (the loader validates ids), but jnp indexing would clamp, so the loop checks ranges."""
    return jnp.take(table, prompt_id, axis=0)


def with_prompt_rows(step: Callable) -> Callable:
    """``(state, batch, rng, table) -> step(state, {**batch, prompt_rows: table[batch.prompt_id]}, rng)``."""

    def fn(state, batch, rng, table):
        rows = gather_prompt_rows(table, batch["prompt_id"])
        return step(state, {**batch, PROMPT_ROWS: rows}, rng)

    return fn


def batch_shardings_for(mesh: Mesh, batch_spec: Mapping[str, Any]) -> dict[str, NamedSharding]:
    return {k: sharding.batch_sharding(mesh, len(v.shape)) for k, v in batch_spec.items()}


def jit_train_step(step: Callable, mesh: Mesh, state_shardings, batch_spec: Mapping[str, Any]):
    """``jax.jit`` of ``with_prompt_rows(step)`` with in/out shardings and the state donated."""
    rep = sharding.replicated(mesh)
    return jax.jit(
        with_prompt_rows(step),
        in_shardings=(state_shardings, batch_shardings_for(mesh, batch_spec), rep, rep),
        out_shardings=(state_shardings, rep),
        donate_argnums=(0,),
    )
