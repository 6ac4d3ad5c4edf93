"""Training: sharded pure train steps, optimizer, checkpoints, loop (see DESIGN.md)."""

from wam_jax.train.presets import register_all as _register_all

_register_all()
