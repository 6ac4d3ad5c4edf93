"""Optimizer: AdamW per module group, warm-up + cosine-to-floor schedule, global-norm clip, frozen parts.

The param tree's top-level keys are the groups (``video``, ``motion``, ``vae``, ``text``; TEAM.md contract).
Per stage (paper Table of training configurations):

  * stage 1: ``video`` trains at ``video_lr``; ``motion`` (not in the loss), ``vae``, ``text`` frozen.
  * stages 2/3: ``video`` at ``video_lr``, ``motion`` at ``motion_lr``; ``vae``/``text`` frozen.

Frozen groups go through ``optax.set_to_zero`` inside ``optax.multi_transform``, which keeps NO optimizer
state for them (multi_transform masks each inner transform to its own label). The step computes gradients
only for trainable groups and never touches frozen params (see ``step.py``).

Schedule (HF ``cosine_with_min_lr``, what DiT4DiT uses): linear warm-up from 0 to the peak over
``warmup_steps``, then cosine from the peak down to ``min_lr`` at ``total_steps``; flat afterwards.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import optax

from wam_jax.configs import StageConfig, TrainConfig

GROUPS = ("video", "vae", "text", "motion")
FROZEN = "frozen"


def trainable_groups(stage: int) -> tuple[str, ...]:
    """Top-level param groups updated in ``stage`` (VAE and text encoder are frozen throughout)."""
    if stage == 1:
        return ("video",)
    if stage in (2, 3):
        return ("video", "motion")
    raise ValueError(f"stage must be 1, 2 or 3, got {stage}")


def group_lr(train: TrainConfig, group: str) -> float:
    if group == "video":
        return train.video_lr
    if group == "motion":
        return train.motion_lr
    raise ValueError(f"no learning rate for param group {group!r}; trainable groups are video and motion")


def warmup_cosine(peak: float, warmup_steps: int, total_steps: int, floor: float) -> Callable:
    """lr(step): 0 -> peak linearly over ``warmup_steps``, then cosine peak -> floor at ``total_steps``."""
    if warmup_steps < 0 or total_steps <= 0:
        raise ValueError(f"schedule needs warmup_steps >= 0 and total_steps > 0, got {warmup_steps}, {total_steps}")
    floor = min(floor, peak)
    decay = max(total_steps - warmup_steps, 1)

    def schedule(step):
        step = jnp.asarray(step, jnp.float32)
        warm = peak * step / max(warmup_steps, 1)
        progress = jnp.clip((step - warmup_steps) / decay, 0.0, 1.0)
        cos = floor + (peak - floor) * 0.5 * (1.0 + jnp.cos(math.pi * progress))
        return jnp.where(step < warmup_steps, warm, cos)

    return schedule


def _decay_mask(params):
    # Decay kernels only (ndim >= 2), as HF/DiT4DiT exclude biases and norm scales.
    return jax.tree.map(lambda p: p.ndim >= 2, params)


def param_labels(params: Mapping, stage: int) -> dict:
    """Label tree: each top-level group -> its own name if trainable in ``stage`` else ``frozen``."""
    unknown = sorted(set(params) - set(GROUPS))
    if unknown:
        raise ValueError(f"param tree has unexpected top-level keys {unknown}; expected a subset of {GROUPS}")
    train = set(trainable_groups(stage))
    return {k: jax.tree.map(lambda _, k=k: k if k in train else FROZEN, v) for k, v in params.items()}


def make_optimizer(train: TrainConfig, stage_cfg: StageConfig, stage: int, params: Mapping
                   ) -> tuple[optax.GradientTransformation, dict[str, Callable]]:
    """Return ``(tx, schedules)``; ``tx`` acts on the FULL param tree (frozen groups get zero updates
    and no state). ``schedules[group](step)`` gives each trainable group's learning rate for logging."""
    groups = [g for g in trainable_groups(stage) if g in params]
    if not groups:
        raise ValueError(f"stage {stage}: none of the trainable groups {trainable_groups(stage)} are in the params")
    schedules = {g: warmup_cosine(group_lr(train, g), stage_cfg.warmup_steps, stage_cfg.steps, train.min_lr)
                 for g in groups}
    transforms = {
        g: optax.adamw(schedules[g], b1=train.b1, b2=train.b2, eps=train.eps,
                       weight_decay=train.weight_decay, mask=_decay_mask)
        for g in groups
    }
    transforms[FROZEN] = optax.set_to_zero()
    tx = optax.chain(
        optax.clip_by_global_norm(train.grad_clip) if train.grad_clip > 0 else optax.identity(),
        optax.multi_transform(transforms, lambda p: param_labels(p, stage)),
    )
    return tx, schedules


def ema_update(ema, params, decay: float):
    """EMA of the trainable params: ``ema <- decay * ema + (1 - decay) * params`` (fp32)."""
    return jax.tree.map(lambda e, p: decay * e + (1.0 - decay) * p.astype(e.dtype), ema, params)
