"""Stage-ablation presets (paper Table "Ablation of the three-stage training framework").

Registered on ``import wam_jax.train`` (no jax import):

* ``<base>_wo_stage1`` — stage 2 starts straight from the imported Cosmos-Predict2.5 / Wan2.1 weights
  instead of the stage-1 checkpoint, then stage 3 as usual::

      python -m experiments.stage2 --config cosmos2b_wo_stage1 \\
          --train.init-from /ckpt/cosmos_predict25_2b.safetensors,/ckpt/wan21_vae.pth
      python -m experiments.stage3 --config cosmos2b_wo_stage1 \\
          --train.workdir runs/cosmos2b_wo_stage1/stage3 --train.init-from runs/cosmos2b_wo_stage1/stage2

* ``<base>_wo_stage2`` — stage 3 starts straight from the stage-1 checkpoint (the Motion DiT is attached
  to the stage-1 trunk and trained only on the target-task data)::

      python -m experiments.stage3 --config cosmos2b_wo_stage2     # init-from = <base> stage-1 workdir

``<base>`` is ``cosmos2b`` (paper settings) or ``tiny`` (CPU). Each ablation writes under its own
``runs/<preset>/stageN`` workdir so it never resumes a full run's checkpoints.
"""

from __future__ import annotations

from dataclasses import replace

from wam_jax import configs


def wo_stage1(base: str):
    def make() -> configs.Config:
        cfg = configs.get_config(base)
        name = f"{base}_wo_stage1"
        return replace(cfg, name=name, train=replace(cfg.train, workdir=f"runs/{name}/stage2", init_from=""))

    return make


def wo_stage2(base: str):
    def make() -> configs.Config:
        cfg = configs.get_config(base)
        name = f"{base}_wo_stage2"
        return replace(cfg, name=name, train=replace(cfg.train, workdir=f"runs/{name}/stage3",
                                                     init_from=f"{cfg.train.workdir}/stage1"))

    return make


def register_all() -> None:
    for base in ("tiny", "cosmos2b"):
        for suffix, fn in (("_wo_stage1", wo_stage1), ("_wo_stage2", wo_stage2)):
            if base + suffix not in configs.PRESETS:
                configs.register_preset(base + suffix, fn(base))
