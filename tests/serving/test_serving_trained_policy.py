"""A policy trained for two tiny stage-3 steps by the real training loop (``run_stage`` on DATA's
procedural G1 LeRobot data; the run is a background subprocess started with the session) loads and
infers, with its own config, norm stats and prompt table."""

from __future__ import annotations

import jax
import numpy as np
from serving_constants import IMAGE_SIZE


def test_trained_checkpoint_loads_and_infers(trained_checkpoint):
    from wam_jax.data.lerobot import LeRobotDataset
    from wam_jax.policy import load_policy
    from wam_jax.train.checkpoint import load_for_inference

    _, _, extras = load_for_inference(trained_checkpoint)
    assert extras["step"] == 2  # two optimizer steps were taken and checkpointed
    policy = load_policy(str(trained_checkpoint), max_batch=2)
    assert policy.image_shape == (IMAGE_SIZE, IMAGE_SIZE, 3) and policy.raw_state_dim == 35
    assert sorted(policy.prompts) == ["turn left", "walk forward"]
    # an observation straight from the training dataset's parquet (raw observation.state, 35 floats)
    ds = LeRobotDataset(str(trained_checkpoint.parent / "g1_data"))
    raw = np.asarray(ds.episode_columns(0)["observation.state"][5], np.float32)
    rs = np.random.default_rng(0)
    out = policy.infer({"image": rs.integers(0, 256, policy.image_shape, dtype=np.uint8), "state": raw,
                        "prompt": "walk forward"})
    assert out["actions"].shape == (16, 66) and np.isfinite(out["actions"]).all()
    # same inference config as the untrained tiny checkpoint of test_serving_policy: the compiled program
    # is shared (params are arguments), so loading another checkpoint costs no compilation
    from wam_jax.policy import _jitted_sample

    assert policy.jit_sample_fn is _jitted_sample(policy.model_cfg)
    # Policy.create's serving layout: the Video-DiT block scan unrolled on accelerators only (on CPU it
    # only lengthens the compile), the flow-time constants, the prompts' K/V and fused q/k/v kernels
    unrolled = policy.model_cfg.video.scan_unroll == policy.model_cfg.video.num_blocks
    assert unrolled == (jax.default_backend() != "cpu")
    assert {"time_cond", "text_kv"} <= set(policy.params)
    assert "qkv_proj" in policy.params["model"]["video"]["blocks"]["layers"]["self_attn"]
    md = policy.metadata
    assert md["step"] == 2 and md["embodiment"] == "g1_sim" and md["raw_state_dim"] == 35
