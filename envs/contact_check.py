"""Does MJX-JAX see the contacts C MuJoCo sees? Both collide the same states; differences per geom pair.

    python -m envs.contact_check --task lift_basket --n 8 --seed 1000 [--out runs/contacts.json] [--box-depth]

The states come from a C MuJoCo rollout of the task's scripted expert (``envs.experts.measure``, the
same resets), taken at every policy query. Each state is collided by ``mujoco.mj_forward`` and by one
jitted, vmapped ``mjx.forward`` (MJX-JAX, with ``envs.mjx_contacts`` installed as ``Env`` does), and
per geom pair the report counts the states where

* ``missed``: C has contacts of the pair deeper than ``tol`` (0.05 mm), MJX-JAX none;
* ``extra``: MJX-JAX has contacts of the pair deeper than ``tol``, C none;
* ``repeats``: MJX-JAX has two active contacts of the pair at the same point (one C contact counted
  several times: the fault ``envs.mjx_contacts`` removes);

with the largest difference of the deepest penetration where both have the pair (``depth_diff_mm``).
Contacts are counted where ``dist < 0`` (both engines report near misses inside the margin too; only
penetrating ones make force here, the scenes' margins being 0). This is how session 12 found the repeats
behind Lift Basket's 7-10 / 20 on MJX-JAX (19 / 20 on C).
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict

import numpy as np


def _pairs_c(m, d, names):
    """{(name1, name2): deepest dist} of d's penetrating contacts (C MuJoCo)."""
    out = {}
    for k in range(d.ncon):
        c = d.contact[k]
        if c.dist < 0:
            key = tuple(sorted((names[c.geom1], names[c.geom2])))
            out[key] = min(out.get(key, 0.0), float(c.dist))
    return out


def _pairs_mjx(geom, dist, pos, names):
    """({pair: deepest dist}, {pairs with a repeated point}) of one state's MJX-JAX contacts."""
    out, seen, repeats = {}, set(), set()
    for k in np.flatnonzero(dist < 0):
        key = tuple(sorted((names[geom[k, 0]], names[geom[k, 1]])))
        out[key] = min(out.get(key, 0.0), float(dist[k]))
        point = (key, tuple(pos[k]))
        if point in seen:
            repeats.add(key)
        seen.add(point)
    return out, repeats


def compare(m, datas, model_of=None, batch: int = 64, tol: float = 5e-5) -> dict:
    """Collide every MjData of ``datas`` (one MjModel ``m``) on C MuJoCo and MJX-JAX.

    Returns {"states": n, "pairs": {"g1|g2": {"c_states", "mjx_states", "missed", "extra", "repeats",
    "depth_diff_mm"}}}. ``model_of(d) -> mjx.Model`` gives the MJX model a state is collided with
    (``Env.physics_model``: scenes with children of mocap bodies need their per-state model); default
    ``mjx.put_model(m)`` after installing ``envs.mjx_contacts``.
    ``tol`` (m): a pair only counts as missed / extra when the other engine's contact is deeper (float32
    MJX-JAX and float64 C disagree on the sign of a 1e-7 m resting contact)."""
    import jax
    import jax.numpy as jnp
    import mujoco
    from mujoco import mjx

    from envs import mjx_contacts

    mjx_contacts.install()
    if model_of is None:
        mx = mjx.put_model(m)

        def model_of(d):
            return mx
    names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}" for g in range(m.ngeom)]
    fwd = jax.jit(jax.vmap(lambda d: mjx.forward(model_of(d), d)))
    stats = defaultdict(lambda: {"c_states": 0, "mjx_states": 0, "missed": 0, "extra": 0, "repeats": 0,
                                 "depth_diff_mm": 0.0})
    for lo in range(0, len(datas), batch):
        chunk = datas[lo:lo + batch]
        c_pairs = []
        for d in chunk:
            mujoco.mj_forward(m, d)
            c_pairs.append(_pairs_c(m, d, names))
        pad = chunk + [chunk[-1]] * (batch - len(chunk))  # one compiled batch size
        dx = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[mjx.put_data(m, d) for d in pad])
        con = fwd(dx)._impl.contact
        geom, dist, pos = (np.asarray(a) for a in (con.geom, con.dist, con.pos))
        for i, cp in enumerate(c_pairs):
            jp, rep = _pairs_mjx(geom[i], dist[i], pos[i], names)
            for key in set(cp) | set(jp):
                s = stats["|".join(key)]
                s["c_states"] += key in cp
                s["mjx_states"] += key in jp
                s["missed"] += key in cp and cp[key] < -tol and key not in jp
                s["extra"] += key in jp and jp[key] < -tol and key not in cp
                s["repeats"] += key in rep
                if key in cp and key in jp:
                    s["depth_diff_mm"] = max(s["depth_diff_mm"], round(abs(cp[key] - jp[key]) * 1e3, 3))
    return {"states": len(datas), "pairs": dict(sorted(stats.items()))}


def expert_states(task: str, n: int, seed: int, n_steps: int | None = None):
    """MjData copies of a C MuJoCo expert rollout of ``task`` at every policy query.
    Returns (env, datas): ``env.sim.model`` is the datas' model."""
    import mujoco

    from envs.experts import measure

    datas = []

    def keep(t, obs, state):
        sim = measure.run.last_sim
        for d in sim.datas:
            c = mujoco.MjData(sim.m)
            c.qpos[:], c.qvel[:], c.ctrl[:], c.act[:] = d.qpos, d.qvel, d.ctrl, d.act
            c.mocap_pos[:], c.mocap_quat[:], c.xfrc_applied[:] = d.mocap_pos, d.mocap_quat, d.xfrc_applied
            datas.append(c)

    measure.run(task, n, seed, "expert", n_steps=n_steps, on_step=keep, sim="c")
    return measure.run.last_sim.env, datas


def table(report: dict, only_differences: bool = True) -> str:
    rows = ["| geom pair | C states | MJX-JAX states | missed | extra | repeats | depth diff (mm) |",
            "| --- | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for k, s in report["pairs"].items():
        if only_differences and not (s["missed"] or s["extra"] or s["repeats"] or s["depth_diff_mm"] > 0.5):
            continue
        rows.append(f"| {k} | {s['c_states']} | {s['mjx_states']} | {s['missed']} | {s['extra']} | "
                    f"{s['repeats']} | {s['depth_diff_mm']:.2f} |")
    return "\n".join(rows)


def main(argv=None):
    from envs.cpu_threads import pin_one_core_for_cpu_jax

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", nargs="+", required=True)
    p.add_argument("--n", type=int, default=8)
    p.add_argument("--seed", type=int, default=1000)
    p.add_argument("--steps", type=int, default=None, help="control steps (default: the task's episode)")
    p.add_argument("--all-pairs", action="store_true", help="list every pair, not just those that differ")
    p.add_argument("--out", default=None, help="JSON report path")
    p.add_argument("--box-depth", action="store_true",
                   help="MJX-JAX with box-box depths along the normal (envs.mjx_box_depth, opt-in)")
    a = p.parse_args(argv)
    pin_one_core_for_cpu_jax()
    if a.box_depth:
        from envs import mjx_contacts

        mjx_contacts.install(box_depth=True)
    reports = {}
    for task in a.task:
        env, datas = expert_states(task, a.n, a.seed, a.steps)
        r = reports[task] = compare(env.sim.model, datas, model_of=env.physics_model)
        print(f"## {task}: {r['states']} states (C expert rollout, N={a.n}, seed {a.seed})")
        print(table(r, only_differences=not a.all_pairs), flush=True)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(reports, f, indent=1)
    return reports


if __name__ == "__main__":
    main()
