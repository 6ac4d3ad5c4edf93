"""envs.cpu_threads: the one-core pin for MJX-JAX on CPU (each check in a fresh process: JAX not started)."""

import os
import subprocess
import sys

import pytest

CODE = """
import os, sys
from envs.cpu_threads import pin_one_core_for_cpu_jax
if sys.argv[1] == "late":
    import jax
    jax.devices()
    try:
        pin_one_core_for_cpu_jax()
    except RuntimeError as e:
        print("REFUSED", e)
    raise SystemExit
pinned = pin_one_core_for_cpu_jax()
import jax, jax.numpy as jnp
a = jnp.eye(6)[None].repeat(32, 0) * 2.0
print("PINNED", pinned, len(os.sched_getaffinity(0)), jax.default_backend(), round(float(jnp.linalg.cholesky(a)[3, 0, 0]) ** 2, 4))
"""


def run(mode, repo_root):
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", CODE, mode], env=env, cwd=repo_root, capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


@pytest.mark.skipif(len(os.sched_getaffinity(0)) < 2, reason="needs a process allowed on >= 2 cores")
def test_pins_before_jax_starts_and_refuses_after(repo_root):
    assert "PINNED True 1 cpu 2.0" in run("early", repo_root)  # one core, and a batched Cholesky still runs
    out = run("late", repo_root)
    assert "REFUSED" in out and "before JAX creates its CPU client" in out
