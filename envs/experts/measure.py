"""Success of a task's scripted expert (or of random tokens) over N randomised resets on C MuJoCo.

    python -m envs.experts.measure --task wipe_board --n 100 --seed 1000 --policy expert
    python -m envs.experts.measure --task wipe_board --n 100 --seed 1000 --policy random

Same resets and loop as ``experiments.collect --measure`` (keys ``split(PRNGKey(seed), n)``, all envs in
one ``envs.cpu_sim.CpuSim`` batch, the policy queried every ``exec_steps`` control steps, root assist of
the env's controller config); ``--policy random`` draws uniform FSQ tokens + gripper commands
(``envs.experts.common.random_token_policy``). Prints one JSON line per task.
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


def run(task: str, n: int, seed: int = 1000, kind: str = "expert", exec_steps: int = 8, n_steps=None,
        on_step=None):
    """Roll ``n`` envs of ``task`` to the episode limit (or until all are done); returns (summary, state).
    ``on_step(t, obs, state)`` is called at every query (diagnostics)."""
    from envs.cpu_sim import CpuSim
    from envs.env import Env

    env = Env(task)
    policy = policy_of(task, kind)
    sim = CpuSim(env, n)
    run.last_sim = sim  # for diagnostics (contacts of an env's MjData)
    state = sim.reset(jax.random.split(jax.random.PRNGKey(seed), n))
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
        state = sim.step(state, chunk[:, t % exec_steps])
        if bool(np.all(np.asarray(state.done))):
            break
    s = np.asarray(state.success)
    out = {"task": task, "policy": kind, "n": n, "seed": seed, "success": int(s.sum()), "rate": float(s.mean()),
           "fell": int(np.asarray(state.fell).sum()), "nan": int(np.asarray(state.nan).sum()),
           "mean_t_success": float(np.asarray(state.success_t)[s].mean()) if s.any() else None,
           "failed_seeds": [int(i) for i in np.flatnonzero(~s)][:50],
           "wall_s": round(time.time() - t0, 1), "assist": float(env.controller.cfg.assist)}
    return out, state


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", nargs="+", required=True)
    p.add_argument("--n", type=int, default=100)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--policy", default="expert", choices=("expert", "random"))
    p.add_argument("--steps", type=int, default=None, help="control steps (default: the task's episode)")
    a = p.parse_args(argv)
    res = []
    for t in a.task:
        r, _ = run(t, a.n, a.seed, a.policy, n_steps=a.steps)
        print(json.dumps(r), flush=True)
        res.append(r)
    return res


if __name__ == "__main__":
    main()
