"""Training system: sharded == single device, multi-process, exact resume after kill -9, crash during save,
cross-mesh restore, stage chaining, NaN guard. Scenarios are grouped into few subprocesses (compiles and
process start-up are the cost on 2 cores); all use the tiny preset with fp32 compute and the real MotionWAM.
One uninterrupted 6-step run (the ``reference_run`` fixture) is the reference of all three tests."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from fast_xla import FAST_XLA_FLAGS

HERE = Path(__file__).resolve().parent


def xla_flags(n: int) -> str:
    # fast_xla's options in every process of a test: bitwise comparisons between them stay valid
    return f"--xla_force_host_platform_device_count={n} {FAST_XLA_FLAGS}"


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


# The reference run checkpoints at steps 3 and 6 (the other runs every 2 steps: the same compiled step, and
# checkpoints do not change the numbers, so the kill -9 / crash run still has to match it bit for bit).
REF_CKPT_EVERY = 3


@pytest.fixture(scope="module")
def reference_run(fake_devices, tmp_path_factory, cache_env) -> Path:
    """One uninterrupted stage-2 run_stage: ``H.test_config`` (6 steps, 2x4 mesh) checkpointed at steps 3
    and 6, on process 0's data of ``H.factory(local_batch=8)``; the tests compare their runs against it."""
    out = tmp_path_factory.mktemp("reference") / "run"
    code = PRELUDE + f"""
cfg = H.test_config({str(out)!r}, ckpt_every={REF_CKPT_EVERY})
loop.run_stage(cfg, 2, data_factory=H.factory(local_batch=8))
print("REFERENCE OK")
"""
    proc = fake_devices(code, n=8, env={**cache_env, "XLA_FLAGS": xla_flags(8)}, timeout=1800)
    assert "REFERENCE OK" in proc.stdout
    return out


@pytest.mark.fake_devices
def test_sharded_equals_single_device_restore_chain_and_nan_guard(fake_devices, tmp_path, cache_env,
                                                                  reference_run):
    code = PRELUDE + f"""
import dataclasses
from wam_jax.train.loop import Trainer, select_batch
tmp = {str(tmp_path)!r}
out = {str(reference_run)!r}
cfg = H.test_config(out, ckpt_every={REF_CKPT_EVERY})  # the reference run's: 6 steps, 2x4 mesh

# --- 1. the reference run_stage on the 2x4 mesh == the same 6 steps trained on one device (same global
# batches, prompt table and seed), fp32 tolerance; its checkpoint restores onto either mesh, identical arrays
l8 = [json.loads(x)["loss"] for x in open(out + "/metrics.jsonl")]
cfg_i, params_i, extras = checkpoint.load_for_inference(out)
table = jnp.asarray(extras["prompt_table"].table)  # the table run_stage trained with
spec = jax.ShapeDtypeStruct(table.shape, table.dtype)
mesh8 = sharding.make_mesh(cfg.mesh)
mesh1 = sharding.make_mesh(configs.MeshConfig(data=1, fsdp=1), devices=jax.devices()[:1])
tr8, tr1 = Trainer(cfg, 2, mesh8, spec), Trainer(cfg, 2, mesh1, spec)
n_sharded = sum(1 for s in jax.tree.leaves(tr8.state_shardings.params) if any(a is not None for a in s.spec))
assert n_sharded >= 10, n_sharded  # the comparison must actually exercise FSDP-sharded params

data = H.SyntheticData(cfg, 2, H.PROMPTS, local_batch=8)
st1 = tr1.init(jax.random.PRNGKey(cfg.train.seed))
fresh = {{jax.tree_util.keystr(k): np.array(v)  # a copy: the step donates st1
         for k, v in jax.tree_util.tree_flatten_with_path(st1.params)[0]}}
table1 = jax.device_put(table, sharding.replicated(mesh1))
l1 = []
for s in range(6):
    b = sharding.host_batch_to_global(select_batch(next(data), 2), mesh1)
    st1, m = tr1.jitted(b)(st1, b, jax.random.fold_in(st1.rng, s), table1)
    l1.append(float(m["loss"]))

ck = checkpoint.Checkpointer(out, read_only=True)
st_a, meta, dstate = ck.restore(tr8.abstract_state)
st_b, _, _ = ck.restore(tr1.abstract_state)
assert int(st_a.step) == int(st_b.step) == 6, (int(st_a.step), int(st_b.step))
assert dstate == {{"index": 6, "process": 0}}, dstate
assert all(len(x.sharding.device_set) == 1 for x in jax.tree.leaves(st_b))
for a, b in zip(jax.tree.leaves(st_a), jax.tree.leaves(st_b)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
for a, b in zip(jax.tree.leaves(st_a.params), jax.tree.leaves(st1.params)):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-5, atol=2e-6)
np.testing.assert_allclose(l8, l1, rtol=1e-5)
assert len(l8) == 6 and int(st1.step) == 6 and l8[0] != l8[2]

# --- 2. the inference view of the same checkpoint: config, assets, params
assert cfg_i == cfg and extras["step"] == 6 and extras["prompt_table"].prompts == H.PROMPTS
assert extras["norm_stats"]["g1_sim"]["action"].max.shape == (66,)
for a, b in zip(jax.tree.leaves(params_i), jax.tree.leaves(st_a.params)):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
assert sorted(json.load(open(out + "/config.json"))) == sorted(configs.to_dict(cfg))

# --- 3. stage 2 starts from stage 1's params (--train.init-from): first step has lr 0 -> unchanged
c1 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, workdir=tmp + "/s1"))
out1 = loop.run_stage(c1, 1, data_factory=H.factory(local_batch=8), max_steps=2)  # step 1 has lr > 0
p1 = H.flat_params(out1)
c2 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, workdir=tmp + "/s2b", init_from=out1))
out2 = loop.run_stage(c2, 2, data_factory=H.factory(local_batch=8), max_steps=1)
p2 = H.flat_params(out2)
assert p1.keys() == p2.keys()
for k in p1:
    np.testing.assert_array_equal(p1[k], p2[k], err_msg=k)
assert any(not np.array_equal(fresh[k], p1[k]) for k in p1 if k.startswith("['video']"))  # stage 1 trained

# --- 4. NaN guard: a NaN in batch 2 stops at step 2, nothing after the step-2 checkpoint is written.
# log_every 4: steps 0 and 2 are not boundaries, so their finite flags are read only after the next step
# is dispatched (the loop runs one step ahead); step 3 (checkpoint 4) must not be saved.
c3 = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, workdir=tmp + "/nan", log_every=4,
                                                        ckpt_every=2))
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
def test_two_processes_jax_distributed_agree_with_one_process(tmp_path, cache_env, repo_root, reference_run):
    """2 CPU processes x 4 devices (jax.distributed on localhost) == 1 process x 8 devices (the reference
    run's first 3 steps), same global batches: process p feeds rows [4p, 4p + 4) of the reference run's."""
    worker = PRELUDE + """
out = sys.argv[1]
cfg = H.test_config(out)
class Rows(H.SyntheticData):  # this process's half of the one-process run's batch (seeded as process 0)
    def __next__(self):
        p, self.p = self.p, 0
        try:
            batch = H.SyntheticData.__next__(self)
        finally:
            self.p = p
        return {k: v[4 * p:4 * (p + 1)] for k, v in batch.items()}
f = lambda c, s, pr, process_index=0, process_count=1: Rows(c, s, pr, process_index=process_index,
                                                            process_count=process_count, local_batch=8)
f.prompts = H.PROMPTS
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
    mp = json.loads(outs[0].split("LOSSES ")[1].splitlines()[0])
    sp = [json.loads(x)["loss"] for x in open(reference_run / "metrics.jsonl")][:3]
    assert len(mp) == 3 and mp == pytest.approx(sp, rel=1e-5)
    # both processes wrote one checkpoint together; its params equal the one-process run's at step 3
    import train_helpers as H  # here, in the test process (one CPU device)

    a, b = H.flat_params(tmp_path / "mp"), H.flat_params(reference_run, step=3)
    assert a.keys() == b.keys()
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=2e-5, atol=2e-6, err_msg=k)


@pytest.mark.fake_devices
def test_kill9_resume_bit_identical_and_crash_during_save(tmp_path, cache_env, repo_root, reference_run):
    """One run is interrupted twice: it dies while writing its step-4 checkpoint (step 2 stays the latest
    complete one), resumes, is killed with SIGKILL between checkpoints, resumes again and finishes bit for
    bit equal to the uninterrupted reference run."""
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
print("FINISHED", flush=True)
if mode == "finish_and_compare":  # against the uninterrupted reference run, bit for bit
    ref_dir = sys.argv[3]
    ref, got = H.flat_params(ref_dir), H.flat_params(out)
    assert got.keys() == ref.keys()
    for k in ref:
        assert np.array_equal(ref[k], got[k]), k  # bit for bit
    for d in (out, ref_dir):
        assert checkpoint.Checkpointer(d, read_only=True).latest_step() == 6, d
    print("BITWISE")
"""
    env = {**os.environ, **cache_env, "JAX_PLATFORMS": "cpu", "XLA_FLAGS": xla_flags(8),
           "PYTHONPATH": f"{HERE}{os.pathsep}{repo_root}{os.pathsep}" + os.environ.get("PYTHONPATH", "")}
    run_dir = tmp_path / "run"

    def cmd(*args):
        return [sys.executable, "-c", textwrap.dedent(worker), str(run_dir), *args]

    def resumed_at(stdout):
        line = next((x for x in stdout.splitlines() if x.startswith("[train] resumed stage 2")), None)
        assert line is not None, stdout[-3000:]
        return int(line.split("at step ")[1].split()[0])

    # 1. crash during the step-4 save
    c = subprocess.run(cmd("crash_in_save"), env=env, cwd=repo_root, capture_output=True, text=True,
                       timeout=1800)
    assert c.returncode == 17, c.stdout[-3000:] + c.stderr[-6000:]

    # 2. resume: step 2 is the latest complete checkpoint; then kill -9 between checkpoints (at batch 5)
    p = subprocess.Popen(cmd("block"), env=env, cwd=repo_root, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    marker = Path(str(run_dir) + ".marker")
    t0 = time.time()
    while not marker.exists():
        assert p.poll() is None, p.stdout.read()[-6000:]
        assert time.time() - t0 < 1700, "training never reached batch 5"
        time.sleep(0.2)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert p.returncode == -signal.SIGKILL
    assert resumed_at(p.stdout.read()) == 2

    # 3. resume after the kill, finish, compare with the reference run
    res = subprocess.run(cmd("finish_and_compare", str(reference_run)), env=env, cwd=repo_root,
                         capture_output=True, text=True, timeout=1800)
    assert res.returncode == 0 and "BITWISE" in res.stdout, res.stdout[-3000:] + res.stderr[-6000:]
    assert resumed_at(res.stdout) in (2, 4), res.stdout[-3000:]
    metrics = [json.loads(x) for x in open(run_dir / "metrics.jsonl")]
    assert [m["step"] for m in metrics][-1] == 6
