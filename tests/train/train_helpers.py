"""Shared pieces of the training tests (imported inside fake-device subprocesses).

``SyntheticData`` is a deterministic, resumable stand-in for ``wam_jax.data.loader.make_iterator``: batch i
of process p is a pure function of (seed, i, p), and ``get_state``/``set_state`` carry i, so "same data
order after resume" is exact. ``test_config`` is the tiny preset with fp32 compute and a workdir.
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path

import numpy as np

from wam_jax import configs

PROMPTS = ("walk forward", "turn left", "pick up the bottle")


def test_config(workdir: str, *, steps: int = 6, ckpt_every: int = 2, mesh=None, **train_kw) -> configs.Config:
    cfg = configs.tiny()
    tr = cfg.train
    stages = {f"stage{n}": dataclasses.replace(tr.stage(n), steps=steps, warmup_steps=2) for n in (1, 2, 3)}
    train = dataclasses.replace(tr, workdir=workdir, ckpt_every=ckpt_every, keep_checkpoints=2, log_every=1,
                                **stages, **train_kw)
    m = cfg.model
    # smaller frames keep every step in milliseconds on 2 cores; fp32 compute for exact comparisons
    model = dataclasses.replace(m, compute_dtype="float32", wam=dataclasses.replace(m.wam, image_size=32))
    return dataclasses.replace(cfg, model=model, train=train,
                               mesh=mesh or configs.MeshConfig(data=2, fsdp=4, min_shard_bytes=0))


class SyntheticData:
    """Deterministic per-(index, process) batches with the loader's keys; resumable by index."""

    prompts = PROMPTS

    def __init__(self, cfg, stage, prompts, *, process_index=0, process_count=1, local_batch=None,
                 nan_at: int | None = None, block_at: int | None = None, marker: str | None = None):
        import jax

        self.cfg, self.stage, self.p = cfg, stage, process_index
        self.b = local_batch or cfg.data.per_device_batch * jax.local_device_count()
        self.i = 0
        self.n_prompts = len(prompts)
        self.nan_at, self.block_at, self.marker = nan_at, block_at, marker
        self.norm_stats = _stats(cfg) if stage > 1 else None

    def __iter__(self):
        return self

    def __next__(self):
        if self.block_at is not None and self.i == self.block_at:
            if self.marker:
                Path(self.marker).write_text(str(self.i))
            time.sleep(600)  # the test kills this process here (kill -9 between checkpoints)
        m, w = self.cfg.model.motion, self.cfg.model.wam
        rs = np.random.default_rng([int(self.cfg.data.shuffle_seed), self.i, self.p])
        b, s = self.b, w.image_size
        batch = {
            "frames": rs.integers(0, 256, (b, w.num_frames, s, s * w.num_views, 3), dtype=np.uint8),
            "prompt_id": rs.integers(0, self.n_prompts, (b,), dtype=np.int32),
            "state": rs.uniform(-1, 1, (b, m.state_dim)).astype(np.float32),
            "state_mask": np.ones((b, m.state_dim), bool),
            "actions": rs.uniform(-1, 1, (b, m.horizon, m.action_dim)).astype(np.float32),
            "action_mask": rs.uniform(size=(b, m.horizon, m.action_dim)) < 0.9,
            "embodiment_id": rs.integers(0, m.num_embodiments, (b,), dtype=np.int32),
        }
        if self.nan_at is not None and self.i == self.nan_at:
            batch["actions"][0, 0, 0] = np.nan
        self.i += 1
        return batch

    def get_state(self):
        return {"index": self.i, "process": self.p}

    def set_state(self, state):
        if state["process"] != self.p:
            raise ValueError(f"data state of process {state['process']} restored on process {self.p}")
        self.i = int(state["index"])


def _stats(cfg):
    from wam_jax.data.stats import KeyStats

    def ks(d):
        z = np.zeros(d)
        return KeyStats(100, z - 1, z + 1, z, z + 0.5, z - 0.9, z + 0.9)

    m = cfg.model.motion
    return {"g1_sim": {"observation.state": ks(35), "action": ks(m.action_dim)}}


def factory(**kw):
    def make(cfg, stage, prompts, *, process_index=0, process_count=1):
        return SyntheticData(cfg, stage, prompts, process_index=process_index, process_count=process_count, **kw)

    make.prompts = PROMPTS
    return make


def flat_params(workdir: str | os.PathLike, step: int | None = None) -> dict[str, np.ndarray]:
    """The latest (or ``step``'s) checkpoint's params as {path: array} on one device."""
    from jax.tree_util import keystr, tree_flatten_with_path

    from wam_jax.train.checkpoint import load_for_inference

    _, params, _ = load_for_inference(workdir, step=step, use_ema=False)
    return {keystr(p): np.asarray(v) for p, v in tree_flatten_with_path(params)[0]}


def env_flag(name: str) -> bool:
    return os.environ.get(name, "") not in ("", "0")
