"""wam_jax.policy on a real tiny checkpoint: load, infer, transforms against independent references
(the data pipeline's inverse action transform, SIM's g1 state transform), sample_fn under jit and vmap,
and import hygiene (no mujoco / torch / grain)."""

from __future__ import annotations

import subprocess
import sys

import jax
import numpy as np
import pytest
from serving_constants import IMAGE_SIZE, REPO

from wam_jax import motion_tokens as mt
from wam_jax import policy as wam_policy
from wam_jax.serving.protocol import RequestError


@pytest.fixture(scope="module")
def policy(tiny_checkpoint, server_process):  # server_process: start compiling in parallel
    from wam_jax.policy import load_policy

    return load_policy(str(tiny_checkpoint), max_batch=2)


PROMPTS = ("walk forward", "turn left")  # the tasks of the two procedural episodes


def _raw_state(rs):
    return np.concatenate([rs.uniform(-3, 3, 29), rs.uniform(0, 1, 2), [0, 0, -1], [0.7]]).astype(np.float32)


def test_imports_do_not_pull_mujoco_torch_grain():
    code = (
        "import sys, wam_jax.policy, wam_jax.serving, wam_jax.serving.server, wam_jax.serving.client\n"
        "bad = sorted(m for m in ('mujoco', 'torch', 'grain') if m in sys.modules)\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=REPO)
    # the robot-side client does not even need jax
    code2 = ("import sys, wam_jax.serving.client, wam_jax.serving.chunking\n"
             "assert 'jax' not in sys.modules, 'client imported jax'\n")
    subprocess.run([sys.executable, "-c", code2], check=True, cwd=REPO)


def test_load_and_infer(policy):
    assert sorted(policy.prompts) == sorted(PROMPTS)
    assert policy.image_shape == (IMAGE_SIZE, IMAGE_SIZE, 3)
    assert policy.raw_state_dim == 35 and policy.embodiment_id == 0
    rs = np.random.default_rng(0)
    obs = {"image": rs.integers(0, 256, policy.image_shape, dtype=np.uint8), "state": _raw_state(rs),
           "prompt": PROMPTS[1]}
    out = policy.infer(obs)
    a = out["actions"]
    assert a.shape == (16, 66) and a.dtype == np.float32 and np.isfinite(a).all()
    assert out["motion_tokens"].shape == (16, 2, 32) and out["grippers"].shape == (16, 2)
    np.testing.assert_array_equal(out["motion_tokens"], mt.quantize(a[:, :64]).reshape(16, 2, 32))
    np.testing.assert_array_equal(out["grippers"], a[:, 64:])
    t = out["policy_timing"]
    assert t["infer_ms"] >= t["compute_ms"] > 0 and t["batch_size"] == 1
    # batched path = one device call, same shapes
    outs = policy.infer_batch([obs, {**obs, "prompt": PROMPTS[0]}, obs])
    assert len(outs) == 3 and all(o["actions"].shape == (16, 66) for o in outs)
    assert outs[0]["policy_timing"]["batch_size"] == 2 and outs[2]["policy_timing"]["batch_size"] == 1
    # errors name the problem
    with pytest.raises(RequestError, match="unknown prompt") as ei:
        policy.infer({**obs, "prompt": "dance"})
    assert ei.value.kind == "unknown_prompt"
    with pytest.raises(RequestError, match=rf"expected \({IMAGE_SIZE}, {IMAGE_SIZE}, 3\)"):
        policy.infer({**obs, "image": obs["image"][: IMAGE_SIZE // 2]})
    with pytest.raises(RequestError, match="exactly one of"):
        policy.infer({**obs, "state_normalized": np.zeros(64, np.float32)})


def test_serving_kernel_overrides(policy, tiny_checkpoint, monkeypatch):
    """load_policy(vae_conv_impl=, motion_attention=) swaps only those two config fields (the numerics of
    the gemm convs: test_vae_wan.py's gemm-vs-lax tests); the defaults are the config's on CPU and
    gemm / xla on an accelerator; a bad value names the argument."""
    import dataclasses

    import jax

    from wam_jax.models import wam
    from wam_jax.policy import load_policy

    gemm = load_policy(str(tiny_checkpoint), max_batch=2, vae_conv_impl="gemm", motion_attention="cudnn",
                       host_transfer="pinned_host")
    assert gemm.host_transfer == "pinned_host" and policy.host_transfer == wam_policy.DEFAULT_HOST_TRANSFER
    assert gemm.model_cfg.vae.conv_impl == "gemm" and policy.model_cfg.vae.conv_impl == "lax"
    assert gemm.model_cfg.motion.attention == "cudnn" and policy.model_cfg.motion.attention == "auto"
    assert dataclasses.replace(gemm.model_cfg, vae=policy.model_cfg.vae, motion=policy.model_cfg.motion) \
        == policy.model_cfg
    monkeypatch.setattr(jax, "default_backend", lambda: "gpu")
    on_gpu = wam.serving_kernels_config(policy.model_cfg)
    assert (on_gpu.vae.conv_impl, on_gpu.motion.attention) == ("gemm", "xla")
    monkeypatch.undo()
    with pytest.raises(ValueError, match="vae_conv_impl='im2row'"):
        load_policy(str(tiny_checkpoint), vae_conv_impl="im2row")
    with pytest.raises(ValueError, match="motion_attention='flash'"):
        wam.serving_kernels_config(policy.model_cfg, motion_attention="flash")


def test_transforms_match_data_pipeline_and_sim(policy, tiny_checkpoint):
    """state: policy.state_fn == SIM's g1_spec.state_to_model (and its jnp twin); actions: sample_fn ==
    the model's normalised chunk + the data pipeline's unnormalize_actions."""
    from envs import g1_spec
    from wam_jax.data import transforms
    from wam_jax.data.stats import load_norm_stats

    stats = load_norm_stats(tiny_checkpoint / "norm_stats.json")["g1_sim"]  # what training saved
    rs = np.random.default_rng(3)
    raw = np.stack([_raw_state(rs) for _ in range(2)])
    ours = np.stack([policy.state_fn(r) for r in raw])
    st = stats["observation.state"]
    sims = g1_spec.state_to_model(raw, {"min": st.min, "max": st.max})
    # dims whose dataset range is 0 (e.g. gravity z of an always-upright dataset) map to 0 on every path
    const = np.concatenate([np.zeros(58, bool), (st.max - st.min)[29:35] < 1e-8])
    np.testing.assert_allclose(ours, sims, atol=1e-5)
    np.testing.assert_array_equal(ours[:, const], 0.0)
    np.testing.assert_allclose(np.asarray(jax.jit(policy.state_fn_jax)(raw)), ours, atol=1e-5)  # on-device twin

    obs = {"image": rs.integers(0, 256, (2, *policy.image_shape), dtype=np.uint8), "state": ours,
           "prompt_id": np.array([0, 1], np.int32), "embodiment_id": np.zeros(2, np.int32)}
    key = jax.random.PRNGKey(7)
    got = np.asarray(policy.jit_sample_fn(policy.params, obs, key))  # the compiled B=2 program
    # reference: the same compiled program with identity de-normalisation (params are arguments), then the
    # data pipeline's own inverse transform (cache_text's exactness is tested in tests/models)
    ident = {**policy.params, "action_scale": np.ones_like(policy.params["action_scale"]),
             "action_offset": np.zeros_like(policy.params["action_offset"])}
    norm = policy.jit_sample_fn(ident, obs, key)
    spec = transforms.get_embodiment("g1_sim")
    want = spec.unnormalize_actions(np.asarray(norm), stats)
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    assert not np.allclose(got[..., 64:], np.asarray(norm)[..., 64:])  # the gripper stats did act


def test_sample_fn_jits_and_vmaps(policy):
    """vmap over a leading env-group axis of the simulator's raw-proprio entry point (sample_fn_raw ->
    sample_fn) == per-group calls of the compiled sample_fn on host-normalised states."""
    rs = np.random.default_rng(5)
    n, b = 2, 1
    raw = np.stack([[_raw_state(rs)] for _ in range(n)])  # (n, b, 35)
    obs = {"image": rs.integers(0, 256, (n, b, *policy.image_shape), dtype=np.uint8), "state": raw,
           "prompt_id": np.array([[0], [1]], np.int32)}
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    vm = jax.jit(jax.vmap(policy.sample_fn_raw, in_axes=(None, 0, 0)))(policy.params, obs, keys)
    assert vm.shape == (n, b, 16, 66)
    for i in range(n):
        one = {"image": obs["image"][i], "state": np.stack([policy.state_fn(r) for r in raw[i]]),
               "prompt_id": obs["prompt_id"][i], "embodiment_id": np.zeros(b, np.int32)}
        ref = policy.jit_sample_fn(policy.params, one, keys[i])  # the compiled B=1 program of sample_fn
        np.testing.assert_allclose(np.asarray(vm[i]), np.asarray(ref), rtol=1e-4, atol=1e-4)
    assert not np.allclose(np.asarray(vm[0]), np.asarray(vm[1]))  # different prompt/noise -> different chunk


def test_infer_is_sample_fn_on_one_packed_transfer(policy):
    """infer's device call (the request packed into one uint8 buffer, unpacked by bit casts inside the
    program) gives sample_fn's chunk for the same observation and call key [seed, call count]."""
    rs = np.random.default_rng(11)
    obs = {"image": rs.integers(0, 256, policy.image_shape, dtype=np.uint8), "state": _raw_state(rs),
           "prompt": PROMPTS[0]}
    prep = policy.prepare(obs)
    key = np.asarray([policy._seed, (policy._calls + 1) & 0xFFFFFFFF], np.uint32)  # the next call's key
    got = policy.infer(obs)["actions"]
    one = {"image": prep.image[None], "state": prep.state[None], "prompt_id": np.array([prep.prompt_id], np.int32),
           "embodiment_id": np.array([prep.embodiment_id], np.int32)}
    ref = np.asarray(policy.jit_sample_fn(policy.params, one, key))[0]
    np.testing.assert_allclose(got, ref, rtol=1e-5, atol=1e-5)

    # every host_transfer mode gives the same chunk for the same call key (``got``: the default,
    # "pinned_view": "pinned_host" with one persistent buffer written in place); "pinned_out": the numpy
    # request into the call, only the result in pinned host memory; "device": both copies around the
    # program; "pinned_host": the request in pinned host memory, both copies inside the program
    assert policy.host_transfer == "pinned_view" == wam_policy.DEFAULT_HOST_TRANSFER
    for mode in ("device", "pinned_host", "pinned_out"):
        policy.host_transfer = mode
        try:
            policy._calls -= 1  # replay the call above: the same key [seed, call count]
            other = policy.infer(obs)["actions"]
        finally:
            policy.host_transfer = wam_policy.DEFAULT_HOST_TRANSFER
        np.testing.assert_array_equal(other, got, err_msg=mode)
    policy.spin_wait = True  # polling for the result instead of sleeping on it: the same chunk
    try:
        policy._calls -= 1
        np.testing.assert_array_equal(policy.infer(obs)["actions"], got)
    finally:
        policy.spin_wait = False
    # "pinned_view" reads each call's bytes afresh from its one buffer: a second, different request
    # gives that request's chunk (as "pinned_out" does), not the first one's
    obs_b = {**obs, "image": 255 - obs["image"]}
    first = policy.infer(obs)
    staged = policy._call_for(1)[3]
    via_view = policy.infer(obs_b)["actions"]
    assert policy._call_for(1)[3] is staged and staged.array.sharding.memory_kind == "pinned_host"
    policy.host_transfer = "pinned_out"
    try:
        assert policy._call_for(1)[3] is None
        policy._calls -= 1  # the same key as via_view's call
        np.testing.assert_array_equal(via_view, policy.infer(obs_b)["actions"])
    finally:
        policy.host_transfer = wam_policy.DEFAULT_HOST_TRANSFER
    assert not np.array_equal(via_view, first["actions"])
    layout = wam_policy.request_layout(policy.image_shape, policy.state_dim, 1)
    assert wam_policy.host_transfer_shardings("pinned_out")[:2] == (None, None)  # the request as "device"
    assert wam_policy.host_transfer_shardings("pinned_view")[0] is None  # written in place, never put
    out = wam_policy._jitted_sample_packed(policy.model_cfg, layout, "pinned_out")(
        policy.params, layout.pack({**one, "rng": key}))
    assert out.sharding.memory_kind == "pinned_host"
    # the device result: the actions, then their token values rounded on the device (infer's motion_tokens)
    np.testing.assert_array_equal(np.asarray(out)[0, :, : policy.action_dim], got)
    np.testing.assert_array_equal(np.asarray(out)[0, :, policy.action_dim:], mt.quantize(got[:, mt.TOKEN_SLICE]))
    request, _, _ = wam_policy.host_transfer_shardings("pinned_host")
    buf = jax.device_put(layout.pack({**one, "rng": key}), request)  # as run_batch places it
    out = wam_policy._jitted_sample_packed(policy.model_cfg, layout, "pinned_host")(policy.params, buf)
    assert buf.sharding.memory_kind == out.sharding.memory_kind == "pinned_host"
    np.testing.assert_array_equal(np.asarray(out)[0, :, : policy.action_dim], got)
    with pytest.raises(ValueError, match="host_transfer must be one of"):
        policy.host_transfer = "pinned"
    # the serving params carry the VAE encoder only (the policy never decodes)
    assert set(policy.params["model"]["vae"]) == {"encoder", "quant_conv"}


def test_grouped_params_call_is_exact_and_follows_new_params(policy):
    """run_batch's call takes the params as ParamGroups arrays (far fewer than the tree's leaves) and
    gives the tree call's chunk bit for bit; assigning new params re-groups them (never a stale copy)."""
    rs = np.random.default_rng(12)
    obs = {"image": rs.integers(0, 256, policy.image_shape, dtype=np.uint8), "state": _raw_state(rs),
           "prompt": PROMPTS[1]}
    assert policy.group_params
    got = policy.infer(obs)["actions"]
    groups, arrays = policy._grouped
    n_leaves = len(jax.tree.leaves(policy.params))
    assert len(arrays) == groups.num_arrays < n_leaves / 2, (groups.num_arrays, n_leaves)
    policy.group_params = False
    try:
        policy._calls -= 1
        np.testing.assert_array_equal(policy.infer(obs)["actions"], got)
    finally:
        policy.group_params = True
    old = policy.params
    try:
        policy.params = {**old, "action_offset": np.asarray(old["action_offset"]) + 1.0}
        assert policy._grouped is None
        policy._calls -= 1  # the same call key again
        np.testing.assert_allclose(policy.infer(obs)["actions"], got + 1.0, rtol=0, atol=1e-5)
    finally:
        policy.params = old


def test_packed_layout_round_trips_bits_and_names_bad_fields():
    import jax.numpy as jnp

    from wam_jax.serving.packing import PackedLayout

    rs = np.random.default_rng(3)
    f = rs.standard_normal((2, 5)).astype(np.float32)
    f[0, 0] = np.nan
    arrays = {"img": rs.integers(0, 256, (2, 3, 3), dtype=np.uint8), "f": f,
              "i": np.array([-7, 2**31 - 1, -(2**31)], np.int32), "k": np.array([1, 2**32 - 1], np.uint32),
              "h": rs.standard_normal(3).astype(np.float16)}
    layout = PackedLayout.of({k: (v.shape, v.dtype) for k, v in arrays.items()})
    assert layout.nbytes % 8 == 0 and all(off % 8 == 0 for *_, off in layout.fields)
    buf = layout.pack(arrays)
    out = jax.jit(layout.unpack)(jnp.asarray(buf))
    for k, v in arrays.items():
        assert out[k].dtype == v.dtype and out[k].shape == v.shape
        np.testing.assert_array_equal(np.asarray(out[k]).view(np.uint8), v.view(np.uint8))  # bit-exact
    # pack_into an existing (dirty) buffer writes the same field bytes as pack; padding is left alone
    dirty = np.full((layout.nbytes,), 0xAB, np.uint8)
    assert layout.pack_into(dirty, arrays) is dirty
    for name, shape, dtype, off in layout.fields:
        n = int(np.prod(shape)) * np.dtype(dtype).itemsize
        np.testing.assert_array_equal(dirty[off: off + n], buf[off: off + n], err_msg=name)
    with pytest.raises(ValueError, match=f"uint8\\[{layout.nbytes}\\] buffer"):
        layout.pack_into(np.zeros((layout.nbytes - 8,), np.uint8), arrays)
    with pytest.raises(ValueError, match="'f' must be float32"):
        layout.pack({**arrays, "f": f[:1]})
    with pytest.raises(KeyError, match="'k' missing"):
        layout.pack({k: v for k, v in arrays.items() if k != "k"})
    with pytest.raises(ValueError, match="bool"):
        PackedLayout.of({"b": ((2,), np.bool_)})
