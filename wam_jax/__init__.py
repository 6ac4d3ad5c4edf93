"""wam_jax: MotionWAM (World Action Model for whole-body Unitree G1 control) in JAX/Flax."""

__version__ = "0.1.0"
