"""Record simulated G1 demonstrations as LeRobot v2.1 datasets (50 Hz) for the three training stages.

    python -m experiments.collect --out data/sim --episodes-per-task 2 --image-size 64

Episodes run on C MuJoCo (``envs.cpu_sim.CpuSim``: the env's own reset, token controller, root assist and
success predicate; faster than MJX-JAX on a CPU) and are filmed with the evaluator's egocentric ray-cast
renderer (``envs.render.Renderer``), i.e. through the observation / render path the policy sees at eval.
Every control step is one dataset frame: ``observation.images.ego`` (uint8 RGB), ``observation.state`` (the
raw 35-d proprio of envs/g1_spec.py), ``action`` (the 66-d action executed: 64 motion-token values + 2
grippers), the task prompt; embodiment tag ``g1_sim`` in ``meta/info.json``.

Stage sets written under ``out``:

* ``stage1/``: video only (no embodiment tag): expert task episodes plus non-task motion (wandering:
  random walk / turn / squat / reach commands through the same tokenizer), the egocentric-video stage.
* ``stage2/g1_sim/`` + ``stage2/arm7_sim/``: a heterogeneous mixture with two action layouts: the G1
  token actions, and a joint-space view of the same robot's right arm (``arm7_sim``: 7 joint angles +
  gripper as state, the commanded 7 arm joint targets + gripper as action), so per-embodiment projectors
  and masks are exercised.
* ``stage3/``: the nine-task demonstrations (expert policy per task, ``g1_sim``).

Tasks whose expert does not exist fall back to random tokens for the video-only stage and are skipped
in the action stages; episodes are kept whether or not they succeeded only when ``keep_failures``.
"""

from __future__ import annotations

import dataclasses
import importlib
import sys
import time
from pathlib import Path

import numpy as np

G1_EMBODIMENT = "g1_sim"
ARM_EMBODIMENT = "arm7_sim"
IMAGE_KEY = "observation.images.ego"


@dataclasses.dataclass
class Episode:
    task: str
    prompt: str
    frames: np.ndarray  # (T, S, S, 3) uint8
    state: np.ndarray  # (T, 35) raw proprio
    action: np.ndarray  # (T, 66)
    arm_targets: np.ndarray  # (T, 7) right-arm joint targets the controller commanded
    success: bool


def expert_policy(task: str):
    """The scripted expert of ``task`` (envs/experts/<task>.py ``policy``), or None."""
    try:
        mod = importlib.import_module(f"envs.experts.{task}")
    except ImportError:
        return None
    return getattr(mod, "policy", None)


def wander_policy(params, obs, rng, horizon: int = 16):
    """Non-task motion for the video stage: a random base command, squat depth, waist and arm poses
    (held for one chunk), encoded by the motion tokenizer like every other action."""
    import jax
    import jax.numpy as jnp

    from envs import tokenizer_motions as tm
    from envs.experts import wholebody as wb

    k = jax.random.split(rng, 6)
    lo_l, hi_l = wb.arm_limits("left")
    lo_r, hi_r = wb.arm_limits("right")
    plan = wb.Plan(
        vx=jax.random.uniform(k[0], (), minval=-0.2, maxval=0.35),
        vy=jax.random.uniform(k[1], (), minval=-0.15, maxval=0.15),
        wz=jax.random.uniform(k[2], (), minval=-0.6, maxval=0.6),
        height=jax.random.uniform(k[3], (), minval=0.55, maxval=0.75),
        waist=jax.random.uniform(k[4], (3,), minval=wb.WAIST_LO * 0.6, maxval=wb.WAIST_HI * 0.6),
        arm_l=lo_l + (hi_l - lo_l) * jax.random.uniform(k[5], (7,), minval=0.3, maxval=0.7),
        arm_r=lo_r + (hi_r - lo_r) * jax.random.uniform(k[5], (7,), minval=0.3, maxval=0.7),
        grip=jnp.ones(2),
    )
    del tm
    return wb.chunk(params, obs, plan, horizon)


def record(task: str, n_episodes: int, *, policy=None, image_size: int = 64, seed: int = 0,
           max_steps: int | None = None, tail: int = 10, exec_steps: int = 8) -> list[Episode]:
    """Run ``n_episodes`` of ``task`` in parallel on C MuJoCo and film them; each episode ends ``tail``
    frames after success / fall, or at ``max_steps`` (default: the task's episode length)."""
    import jax
    import jax.numpy as jnp

    from envs.cpu_sim import CpuSim
    from envs.env import Env
    from envs.render import Renderer, View

    env = Env(task)
    policy = policy or expert_policy(task)
    if policy is None:
        raise KeyError(f"task {task!r} has no expert (envs/experts/{task}.py); pass policy=")
    params = env.controller.params
    sim = CpuSim(env, n_episodes)
    renderer = Renderer.create(env.sim.model, image_size, image_size)
    render = jax.jit(lambda v: renderer.render_batch(v)[0])
    obs_fn = jax.jit(jax.vmap(env.observe))
    pol = jax.jit(jax.vmap(policy, in_axes=(None, 0, 0)))
    proprio = jax.jit(jax.vmap(env.proprio))
    n = n_episodes
    steps = max_steps or env.episode_steps
    k_reset, k_pol = jax.random.split(jax.random.PRNGKey(seed))
    state = sim.reset(jax.random.split(k_reset, n))
    frames, states, actions, arms = [], [], [], []
    end = np.full(n, steps)
    chunk = None
    for t in range(steps):
        if t % exec_steps == 0:
            k_pol, sub = jax.random.split(k_pol)
            chunk = pol(params, obs_fn(state), jax.random.split(sub, n))
        d = sim.datas
        view = View(*(jnp.asarray(np.stack([getattr(x, f) for x in d]), jnp.float32)
                      for f in ("cam_xpos", "cam_xmat", "geom_xpos", "geom_xmat")))
        frames.append(np.asarray(render(view)))
        states.append(np.asarray(proprio(state.data)))
        a = chunk[:, t % exec_steps]
        actions.append(np.asarray(a))
        state = sim.step(state, a)
        arms.append(np.stack([x.ctrl[env.sim.robot.act_joints[22:29]] for x in sim.datas]))
        done = np.asarray(state.done)
        end = np.where(done & (end == steps), np.minimum(t + 1 + tail, steps), end)
        if np.all(t + 1 >= end):
            break
    T = len(frames)
    frames, states, actions, arms = (np.stack(x, 1) for x in (frames, states, actions, arms))
    success = np.asarray(state.success)
    out = []
    for i in range(n):
        L = int(min(end[i], T))
        out.append(Episode(task=task, prompt=env.task.prompt, frames=frames[i, :L], state=states[i, :L].astype(np.float32),
                           action=actions[i, :L].astype(np.float32), arm_targets=arms[i, :L].astype(np.float32),
                           success=bool(success[i])))
    return out


def _writer(root, embodiment, robot_type="unitree_g1"):
    from wam_jax.data.lerobot import LeRobotWriter

    return LeRobotWriter(root, fps=50.0, version="v2.1", robot_type=robot_type, embodiment=embodiment,
                         overwrite=True)


def write_g1(root, episodes: list[Episode], *, video_only: bool = False) -> Path:
    w = _writer(root, None if video_only else G1_EMBODIMENT)
    for e in episodes:
        cols = {} if video_only else {"observation.state": e.state, "action": e.action}
        w.add_episode(videos={IMAGE_KEY: e.frames}, columns=cols, task=e.prompt)
    return w.finalize()


def write_arm7(root, episodes: list[Episode]) -> Path:
    """The joint-space right-arm view of G1 episodes in the ``arm7_sim`` layout (state 8, action 8)."""
    w = _writer(root, ARM_EMBODIMENT, robot_type="unitree_g1_right_arm")
    for e in episodes:
        grip_state = e.state[:, 30:31]
        grip_cmd = e.action[:, 65:66]
        w.add_episode(videos={IMAGE_KEY: e.frames},
                      columns={"observation.state": np.concatenate([e.state[:, 22:29], grip_state], 1),
                               "action": np.concatenate([e.arm_targets, grip_cmd], 1)},
                      task=e.prompt)
    return w.finalize()


def nine_tasks() -> list[str]:
    from envs.tasks.base import list_tasks

    return list_tasks()


def collect_default(out_root, episodes_per_task: int = 2, image_size: int = 64, *, seed: int = 0,
                    tasks=None, max_steps: int | None = 300, wander_episodes: int | None = None,
                    keep_failures: bool = True, log=print) -> dict[str, Path]:
    """Write stage1/, stage2/{g1_sim,arm7_sim}/ and stage3/ under ``out_root``; returns their roots.

    ``max_steps`` caps every episode (300 = 6 s at 50 Hz keeps the default set to a few minutes on two
    cores); ``keep_failures`` keeps expert episodes that did not reach success (flagged in the log)."""
    out = Path(out_root)
    tasks = list(tasks) if tasks is not None else nine_tasks()
    demos: dict[str, list[Episode]] = {}
    for i, task in enumerate(tasks):
        pol = expert_policy(task)
        if pol is None:
            log(f"[collect] {task}: no expert yet, skipped in the action stages")
            continue
        t0 = time.time()
        eps = record(task, episodes_per_task, policy=pol, image_size=image_size, seed=seed + 100 * i,
                     max_steps=max_steps)
        ok = sum(e.success for e in eps)
        log(f"[collect] {task}: {ok}/{len(eps)} expert successes, {sum(len(e.state) for e in eps)} frames, "
            f"{time.time() - t0:.0f}s")
        demos[task] = eps if keep_failures else [e for e in eps if e.success]
    if not any(demos.values()):
        raise RuntimeError(f"collect: no demonstrations recorded for tasks {tasks}")
    n_wander = wander_episodes if wander_episodes is not None else max(2, episodes_per_task)
    wander_task = tasks[0]
    t0 = time.time()
    wander = record(wander_task, n_wander, policy=wander_policy, image_size=image_size, seed=seed + 7,
                    max_steps=max_steps or 300)
    log(f"[collect] non-task motion: {n_wander} episodes in the {wander_task} scene, {time.time() - t0:.0f}s")
    all_demos = [e for eps in demos.values() for e in eps]
    half = [e for eps in demos.values() for e in eps[: max(1, len(eps) // 2)]]
    roots = {
        "stage1": write_g1(out / "stage1", all_demos + wander, video_only=True),
        "stage2/g1_sim": write_g1(out / "stage2" / "g1_sim", half + wander),
        "stage2/arm7_sim": write_arm7(out / "stage2" / "arm7_sim", all_demos),
        "stage3": write_g1(out / "stage3", all_demos),
    }
    for k, v in roots.items():
        log(f"[collect] wrote {k}: {v}")
    return roots


def expert_success(task: str, n: int, seed: int = 1000, exec_steps: int = 8) -> dict:
    """Success of the task's expert over ``n`` randomised resets (keys ``split(PRNGKey(seed), n)``), no
    rendering, all envs batched in one C MuJoCo CpuSim: the one-off measurement behind the README table
    (the loop of :func:`envs.experts.measure.run`)."""
    from envs.experts import measure

    if expert_policy(task) is None:
        raise KeyError(f"task {task!r} has no expert (envs/experts/{task}.py)")
    return measure.run(task, n, seed, "expert", exec_steps)[0]


@dataclasses.dataclass
class CollectArgs:
    out: str = "data/sim"
    episodes_per_task: int = 2
    image_size: int = 64
    seed: int = 0
    max_steps: int = 300
    tasks: tuple[str, ...] = ()  # empty = all registered tasks
    measure: int = 0  # > 0: only measure expert success over this many seeds (from --seed) per task


def main(argv=None):
    import json

    import tyro

    args = tyro.cli(CollectArgs, args=sys.argv[1:] if argv is None else argv)
    print(args)
    if args.measure > 0:
        res = [expert_success(t, args.measure, args.seed) for t in (args.tasks or nine_tasks())
               if expert_policy(t) is not None]
        for r in res:
            print(json.dumps(r))
        return res
    return collect_default(args.out, args.episodes_per_task, args.image_size, seed=args.seed,
                           tasks=args.tasks or None, max_steps=args.max_steps)


if __name__ == "__main__":
    main()
