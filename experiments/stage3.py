"""Stage-3 training entry point: `python -m experiments.stage3 [--config NAME] [overrides]`."""

from wam_jax.train.loop import main_stage

if __name__ == "__main__":
    main_stage(3)
