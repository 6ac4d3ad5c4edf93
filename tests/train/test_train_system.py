"""Training system: sharded == single device, multi-process, exact resume after kill -9, crash during save,
cross-mesh restore, stage chaining, NaN guard. Scenarios are grouped into few subprocesses (compiles are
the cost on 2 cores); all use the tiny preset with fp32 compute and the real MotionWAM."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

HERE = Path(__file__).resolve().parent
# XLA:CPU at LLVM -O0 compiles the tiny MotionWAM step ~3x faster; every process of a test uses the same
# flags, so bitwise comparisons stay valid.
FAST_XLA = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"


def xla_flags(n: int) -> str:
    return f"--xla_force_host_platform_device_count={n} {FAST_XLA}"


@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    d = tmp_path_factory.mktemp("jax_cache")
    return {"JAX_COMPILATION_CACHE_DIR": str(d), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
            "JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES": "0", "PYTHONPATH": f"{HERE}{os.pathsep}"
            + os.environ.get("PYTHONPATH", "")}


PRELUDE = """
import json, sys, numpy as np, jax, jax.numpy as jnp
import train_helpers as H
from wam_jax import configs
from wam_jax.train import loop, sharding, checkpoint
"""


@pytest.mark.fake_devices
def test_sharded_equals_single_device_restore_chain_and_nan_guard(fake_devices, tmp_path, cache_env):
    code = PRELUDE + f"""
import dataclasses
from wam_jax.train.loop import Trainer, select_batch
tmp = {str(tmp_path)!r}
cfg = H.test_config(tmp + "/s2")  # 6 steps, 2x4 mesh: the same compiled step as the other tests

# --- 1. 2x4-mesh training == single-device training (same global batches), fp32 tolerance
def train(mesh, n):
    data = H.SyntheticData(cfg, 2, H.PROMPTS, local_batch=8)
    table = jnp.asarray(np.arange(3 * cfg.model.text.max_tokens, dtype=np.int32).reshape(3, -1) % 250)
    tr = Trainer(cfg, 2, mesh, jax.ShapeDtypeStruct(table.shape, table.dtype))
    st = tr.init(jax.random.PRNGKey(0))
    losses = []
    for s in range(n):
        b = sharding.host_batch_to_global(select_batch(next(data), 2), mesh)
        st, m = tr.jitted(b)(st, b, jax.random.fold_in(st.rng, s), jax.device_put(table, sharding.replicated(mesh)))
        losses.append(float(m["loss"]))
    return tr, st, losses

mesh8 = sharding.make_mesh(cfg.mesh)
mesh1 = sharding.make_mesh(configs.MeshConfig(data=1, fsdp=1), devices=jax.devices()[:1])
tr8, st8, l8 = train(mesh8, 3)
tr1, st1, l1 = train(mesh1, 3)
n_sharded = sum(1 for s in jax.tree.leaves(tr8.state_shardings.params) if any(a is not None for a in s.spec))
assert n_sharded >= 10, n_sharded  # the comparison must actually exercise FSDP-sharded params
for a, b in zip(jax.tree.leaves(st8.params), jax.tree.leaves(st1.params)):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=2e-6)
np.testing.assert_allclose(l8, l1, rtol=1e-5)
assert int(st8.step) == 3 and l8[0] != l8[2]

# --- 2. run_stage on the 2x4 mesh, then restore onto a 1-device mesh: identical arrays
out = loop.run_stage(cfg, 2, data_factory=H.factory(local_batch=8), max_steps=3)
ck = checkpoint.Checkpointer(out, read_only=True)
st_a, meta, dstate = ck.restore(tr8.abstract_state)
st_b, _, _ = ck.restore(tr1.abstract_state)
assert int(st_b.step) == 3 and dstate == {{"index": 3, "process": 0}}, (int(st_b.step), dstate)
assert all(len(x.sharding.device_set) == 1 for x in jax.tree.leaves(st_b))
for a, b in zip(jax.tree.leaves(st_a), jax.tree.leaves(st_b)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
cfg_i, params_i, extras = checkpoint.load_for_inference(out)
assert cfg_i == cfg and extras["step"] == 3 and extras["prompt_table"].prompts == H.PROMPTS
assert extras["norm_stats"]["g1_sim"]["action"].max.shape == (66,)
for a, b in zip(jax.tree.leaves(params_i), jax.tree.leaves(st_a.params)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
assert sorted(json.load(open(out + "/config.json"))) == sorted(configs.to_dict(cfg))

# --- 3. stage 2 starts from stage 1's params (--train.init-from): first step has lr 0 -> unchanged
c1 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, workdir=tmp + "/s1"))
out1 = loop.run_stage(c1, 1, data_factory=H.factory(local_batch=8), max_steps=3)
p1 = H.flat_params(out1)
c2 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, workdir=tmp + "/s2b", init_from=out1))
out2 = loop.run_stage(c2, 2, data_factory=H.factory(local_batch=8), max_steps=1)
p2 = H.flat_params(out2)
assert p1.keys() == p2.keys()
for k in p1:
    np.testing.assert_array_equal(p1[k], p2[k], err_msg=k)
fresh = jax.tree_util.tree_flatten_with_path(tr1.init(jax.random.PRNGKey(0)).params)[0]
fresh = {{jax.tree_util.keystr(k): np.asarray(v) for k, v in fresh}}
assert any(not np.array_equal(fresh[k], p1[k]) for k in p1 if k.startswith("['video']"))  # stage 1 trained

# --- 4. NaN guard: a NaN in batch 2 stops at step 2, nothing after the step-2 checkpoint is written.
# log_every 4: steps 0 and 2 are not boundaries, so their finite flags are read only after the next step
# is dispatched (the loop runs one step ahead); step 3 (checkpoint 4) must not be saved.
c3 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, workdir=tmp + "/nan", log_every=4))
try:
    loop.run_stage(c3, 2, data_factory=H.factory(local_batch=8, nan_at=2))
    raise SystemExit("NaN guard did not stop the run")
except loop.NonFiniteError as e:
    assert e.step == 2 and e.batch_index == 2 and "step 2" in str(e), str(e)
ck = checkpoint.Checkpointer(tmp + "/nan", read_only=True)
assert ck.all_steps() == [2], ck.all_steps()
assert all(np.isfinite(v).all() for v in H.flat_params(tmp + "/nan").values())
print("ALL OK")
"""
    proc = fake_devices(code, n=8, env={**cache_env, "XLA_FLAGS": xla_flags(8)}, timeout=2400)
    assert "ALL OK" in proc.stdout


@pytest.mark.fake_devices
def test_two_processes_jax_distributed_agree_with_one_process(tmp_path, cache_env, repo_root):
    """2 CPU processes x 4 devices (jax.distributed on localhost) == 1 process x 8 devices, same data."""
    worker = PRELUDE + """
out = sys.argv[1]
cfg = H.test_config(out)
if len(sys.argv) > 2:  # single-process reference: concatenate both processes' slices
    class Both(H.SyntheticData):
        def __next__(self):
            parts = []
            for p in (0, 1):
                self.p = p
                parts.append(H.SyntheticData.__next__(self))
                self.i -= 1
            self.i += 1
            self.p = 0
            return {k: np.concatenate([a[k], b[k]]) for a, b in [parts] for k in a}
    f = lambda c, s, pr, process_index=0, process_count=1: Both(c, s, pr, local_batch=4)
    f.prompts = H.PROMPTS
else:
    f = H.factory(local_batch=4)
loop.run_stage(cfg, 2, data_factory=f, max_steps=3)
if jax.process_index() == 0:
    lines = [json.loads(x) for x in open(out + "/metrics.jsonl")]
    print("LOSSES", json.dumps([x["loss"] for x in lines]))
print("PROCESS", jax.process_index(), "OF", jax.process_count(), "DEVICES", jax.device_count())
"""
    env = {**os.environ, **cache_env, "JAX_PLATFORMS": "cpu",
           "XLA_FLAGS": xla_flags(4),
           "PYTHONPATH": f"{HERE}{os.pathsep}{repo_root}{os.pathsep}" + os.environ.get("PYTHONPATH", "")}
    port = 20000 + os.getpid() % 20000
    procs = []
    for i in range(2):
        e = {**env, "WAM_COORDINATOR_ADDRESS": f"localhost:{port}", "WAM_NUM_PROCESSES": "2",
             "WAM_PROCESS_ID": str(i)}
        procs.append(subprocess.Popen([sys.executable, "-c", textwrap.dedent(worker), str(tmp_path / "mp")],
                                      env=e, cwd=repo_root, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                      text=True))
    outs = [p.communicate(timeout=1800)[0] for p in procs]
    if any(p.returncode != 0 for p in procs):  # show both: the first failure is often the other process
        raise AssertionError("\n".join(f"--- process {i} rc={p.returncode} ---\n{o[-5000:]}"
                                        for i, (p, o) in enumerate(zip(procs, outs, strict=True))))
    assert "PROCESS 0 OF 2 DEVICES 8" in outs[0] and "PROCESS 1 OF 2 DEVICES 8" in outs[1]
    env1 = {**env, "XLA_FLAGS": xla_flags(8)}
    ref = subprocess.run([sys.executable, "-c", textwrap.dedent(worker), str(tmp_path / "sp"), "single"], env=env1,
                         cwd=repo_root, capture_output=True, text=True, timeout=1800)
    assert ref.returncode == 0, ref.stdout[-3000:] + ref.stderr[-6000:]
    mp = json.loads(outs[0].split("LOSSES ")[1].splitlines()[0])
    sp = json.loads(ref.stdout.split("LOSSES ")[1].splitlines()[0])
    assert len(mp) == 3 and mp == pytest.approx(sp, rel=1e-5)
    # both processes wrote one checkpoint together; its params equal the one-process run's
    check = PRELUDE + f"""
a, b = H.flat_params({str(tmp_path / 'mp')!r}), H.flat_params({str(tmp_path / 'sp')!r})
assert a.keys() == b.keys()
for k in a:
    np.testing.assert_allclose(a[k], b[k], rtol=2e-5, atol=2e-6, err_msg=k)
print("SAME")
"""
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(check)], env=env, cwd=repo_root,
                       capture_output=True, text=True, timeout=900)
    assert "SAME" in r.stdout, r.stdout[-3000:] + r.stderr[-6000:]


@pytest.mark.fake_devices
def test_kill9_resume_bit_identical_and_crash_during_save(tmp_path, cache_env, repo_root):
    worker = PRELUDE + """
import os
out, mode = sys.argv[1], sys.argv[2]
cfg = H.test_config(out)
kw = {}
if mode == "block":  # stop forever while fetching batch 5 (after the step-4 checkpoint was started)
    kw = dict(block_at=5, marker=out + ".marker")
if mode == "crash_in_save":  # die while the step-4 checkpoint is being written
    orig = checkpoint.Checkpointer.save
    def save(self, step, state, **k):
        r = orig(self, step, state, **k)
        if step == 4:
            os._exit(17)
        return r
    checkpoint.Checkpointer.save = save
loop.run_stage(cfg, 2, data_factory=H.factory(local_batch=8, **kw))
print("FINISHED")
"""
    env = {**os.environ, **cache_env, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": xla_flags(8),
           "PYTHONPATH": f"{HERE}{os.pathsep}{repo_root}{os.pathsep}" + os.environ.get("PYTHONPATH", "")}

    def run(out, mode, **kw):
        return subprocess.run([sys.executable, "-c", textwrap.dedent(worker), str(out), mode], env=env,
                              cwd=repo_root, capture_output=True, text=True, timeout=1800, **kw)

    ref = run(tmp_path / "ref", "plain")
    assert ref.returncode == 0 and "FINISHED" in ref.stdout, ref.stdout[-3000:] + ref.stderr[-6000:]

    # kill -9 between checkpoints, then resume
    killed = tmp_path / "killed"
    p = subprocess.Popen([sys.executable, "-c", textwrap.dedent(worker), str(killed), "block"], env=env, cwd=repo_root,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    marker = Path(str(killed) + ".marker")
    t0 = time.time()
    while not marker.exists():
        assert p.poll() is None, p.stdout.read()[-6000:]
        assert time.time() - t0 < 1700, "training never reached batch 5"
        time.sleep(0.2)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL
    res = run(killed, "plain")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-6000:]
    assert "resumed stage 2" in res.stdout, res.stdout[-3000:]
    resumed_at = int(res.stdout.split("at step ")[1].split()[0])
    assert resumed_at in (2, 4), res.stdout

    # crash during the step-4 save: step 2 stays the latest complete checkpoint and restores
    crash = tmp_path / "crash"
    c = run(crash, "crash_in_save")
    assert c.returncode == 17, c.stdout[-3000:] + c.stderr[-6000:]
    res2 = run(crash, "plain")
    assert res2.returncode == 0, res2.stdout[-3000:] + res2.stderr[-6000:]
    assert "at step 2" in res2.stdout, res2.stdout[-2000:]

    check = PRELUDE + f"""
ref = H.flat_params({str(tmp_path / 'ref')!r})
for other in ({str(killed)!r}, {str(crash)!r}):
    got = H.flat_params(other)
    assert got.keys() == ref.keys()
    for k in ref:
        assert np.array_equal(ref[k], got[k]), (other, k)  # bit for bit
    assert checkpoint.Checkpointer(other, read_only=True).latest_step() == 6
print("BITWISE")
"""
    r = subprocess.run([sys.executable, "-c", textwrap.dedent(check)], env=env, cwd=repo_root,
                       capture_output=True, text=True, timeout=900)
    assert "BITWISE" in r.stdout, r.stdout[-3000:] + r.stderr[-6000:]
    metrics = [json.loads(x) for x in open(killed / "metrics.jsonl")]
    assert [m["step"] for m in metrics][-1] == 6
