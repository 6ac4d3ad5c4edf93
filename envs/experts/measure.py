"""Success of a task's scripted expert (or of random tokens) over N randomised resets on C MuJoCo.

    python -m envs.experts.measure --task wipe_board --n 100 --seed 1000 --policy expert
    python -m envs.experts.measure --task wipe_board --n 100 --seed 1000 --policy random
    python -m envs.experts.measure --task kick_soccer --n 100 --sim warp    # MJX-Warp physics instead

Same resets and loop as ``experiments.collect --measure`` (keys ``split(PRNGKey(seed), n)``, all envs in
one ``envs.cpu_sim.CpuSim`` batch, the policy queried every ``exec_steps`` control steps, root assist of
the env's controller config); ``--policy random`` draws uniform FSQ tokens + gripper commands
(``envs.experts.common.random_token_policy``). ``--sim warp`` steps the same resets and policy keys with
MJX-Warp (``Env(physics="warp")``, jitted and vmapped) instead of C MuJoCo; ``--sim jax`` with MJX-JAX.
Prints one JSON line per task.

``--sim jax`` on a CPU-only machine pins the process to one core before JAX starts
(``envs.cpu_threads``: jaxlib's batched CPU Cholesky can otherwise hang a 2-core machine).
"""

from __future__ import annotations

import argparse
import importlib
import json
import time

import jax
import numpy as np


def policy_of(task: str, kind: str):
    from envs.experts import common

    if kind == "random":
        return common.random_token_policy
    if kind != "expert":
        raise ValueError(f"--policy must be 'expert' or 'random', got {kind!r}")
    mod = importlib.import_module(f"envs.experts.{task}")
    return mod.policy


SIMS = ("c", "warp", "jax")


def run(task: str, n: int, seed: int = 1000, kind: str = "expert", exec_steps: int = 8, n_steps=None,
        on_step=None, sim: str = "c"):
    """Roll ``n`` envs of ``task`` to the episode limit (or until all are done); returns (summary, state).
    ``on_step(t, obs, state)`` is called at every query (diagnostics). ``sim``: "c" (C MuJoCo, CpuSim),
    "warp" (MJX-Warp) or "jax" (MJX-JAX, the ``mjx`` backend's default physics)."""
    from envs.cpu_sim import CpuSim
    from envs.env import Env

    if sim not in SIMS:
        raise ValueError(f"sim must be one of {SIMS}, got {sim!r}")
    env = Env(task, physics="warp", max_envs=n) if sim == "warp" else Env(task)
    policy = policy_of(task, kind)
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    if sim in ("warp", "jax"):
        run.last_sim = None
        state = jax.jit(jax.vmap(env.reset))(keys)
        step = jax.jit(jax.vmap(env.step))
    else:
        cpu = run.last_sim = CpuSim(env, n)  # for diagnostics (contacts of an env's MjData)
        state = cpu.reset(keys)
        step = cpu.step
    obs_fn = jax.jit(jax.vmap(env.observe))
    pol = jax.jit(jax.vmap(policy, in_axes=(None, 0, 0)))
    t0 = time.time()
    chunk = None
    steps = n_steps or env.episode_steps
    for t in range(steps):
        if t % exec_steps == 0:
            obs = obs_fn(state)
            if on_step is not None:
                on_step(t, obs, state)
            chunk = pol(env.controller.params, obs, jax.random.split(jax.random.PRNGKey(seed + 7919 * (t + 1)), n))
        state = step(state, chunk[:, t % exec_steps])
        if bool(np.all(np.asarray(state.done))):
            break
    s = np.asarray(state.success)
    out = {"task": task, "policy": kind, "n": n, "seed": seed, "success": int(s.sum()), "rate": float(s.mean()),
           "fell": int(np.asarray(state.fell).sum()), "nan": int(np.asarray(state.nan).sum()),
           "mean_t_success": float(np.asarray(state.success_t)[s].mean()) if s.any() else None,
           "failed_seeds": [int(i) for i in np.flatnonzero(~s)][:50],
           "wall_s": round(time.time() - t0, 1), "assist": float(env.controller.cfg.assist), "sim": sim}
    if sim == "warp":
        out["overflow"] = int(np.asarray(state.overflow).sum())
    return out, state


def main(argv=None):
    from envs.cpu_threads import pin_one_core_for_cpu_jax

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", nargs="+", required=True)
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--policy", default="expert", choices=("expert", "random"))
    p.add_argument("--steps", type=int, default=None, help="control steps (default: the task's episode)")
    p.add_argument("--sim", default="c", choices=SIMS,
                   help="c: C MuJoCo (default); warp: MJX-Warp; jax: MJX-JAX")
    p.add_argument("--box-depth", action="store_true",
                   help="with --sim jax: box-box depths along the normal (envs.mjx_box_depth, opt-in)")
    a = p.parse_args(argv)
    if a.box_depth and a.sim != "jax":
        p.error("--box-depth changes MJX-JAX's box-box collider: use it with --sim jax")
    if a.sim == "jax" and pin_one_core_for_cpu_jax():
        print("--sim jax on CPU: pinned to one core (envs/cpu_threads.py: jaxlib's batched CPU Cholesky can "
              "hang a larger pool)", flush=True)
    if a.box_depth:
        from envs import mjx_contacts

        mjx_contacts.install(box_depth=True)
    res = []
    for t in a.task:
        r, _ = run(t, a.n, a.seed, a.policy, n_steps=a.steps, sim=a.sim)
        print(json.dumps(r), flush=True)
        res.append(r)
    return res


if __name__ == "__main__":
    main()
