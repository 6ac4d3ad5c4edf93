"""Task interface and registry: scene build onto the robot spec, randomised reset, success, prompt.

A task is a small class; the simulator (envs/env.py) does the rest (controller, physics, faults).

    @register_task
    class MyTask(Task):
        name = "my_task"                       # registry key (snake_case)
        prompt = "Do the thing."               # the language instruction
        episode_seconds = 8.0                  # time limit (control at 50 Hz)

        def build_scene(self, spec):           # add props onto the MjSpec (robot + floor already in it)
            ...
        def setup(self, model):                # after compile: look up ids (plain python ints)
            self.ball = body_id(model, "ball")
        def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
            ...                                # pure JAX: randomise free objects (qpos) / static props (mocap)
            return qpos, mocap_pos, mocap_quat, info   # info: dict of jnp arrays kept in the env state
        def success(self, sim, data, info):    # pure JAX on mjx.Data *or* mujoco.MjData (reads arrays only)
            return bool scalar
        def privileged(self, sim, data, info): # object state for scripted experts (dict of arrays)
            return {...}

Conventions: the robot starts near the origin facing +x (world frame, z up). Randomised static props
(tables, goals, bins) are mocap bodies (``mocap=True``) so each parallel env can place them differently
without a per-env model. Free objects get a free joint. Props collide with the robot through
contype/conaffinity bit 0 (envs/tasks/props.py, envs/g1.py). Geoms must be MJX-JAX primitives (box,
sphere, capsule, plane); cylinders and meshes are not collided by MJX-JAX and not seen by the renderer.

``success`` and ``privileged`` use only array attributes shared by ``mjx.Data`` and ``mujoco.MjData``
(``qpos``, ``qvel``, ``xpos``, ``xquat``, ``site_xpos``, ``geom_xpos``, ``mocap_pos``) and ``jax.numpy``,
so the same predicate runs inside the jitted MJX rollout and on C MuJoCo data in tests.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib
import pkgutil

import numpy as np

_REGISTRY: dict[str, type] = {}
_NOT_TASK_MODULES = {"base", "props"}


class Task:
    """Base class; subclasses set ``name``/``prompt`` and override the hooks below."""

    name: str = ""
    prompt: str = ""
    episode_seconds: float = 8.0
    robot_xy_noise: float = 0.02  # reset: robot base xy jitter (m)
    robot_yaw_noise: float = 0.05  # rad
    joint_noise: float = 0.02  # rad, on the 29 joints around the default pose

    # -- scene --------------------------------------------------------------------------------------
    def build_scene(self, spec) -> None:  # noqa: D401 - hook
        """Add the task's props onto ``spec`` (an MjSpec holding the robot and the floor)."""

    def setup(self, model) -> None:
        """Called once after compile with the ``mujoco.MjModel``: store ids as plain ints."""

    # -- episode ------------------------------------------------------------------------------------
    def reset_objects(self, rng, sim, qpos, mocap_pos, mocap_quat):
        """Randomise objects. Pure JAX. Returns ``(qpos, mocap_pos, mocap_quat, info)``."""
        return qpos, mocap_pos, mocap_quat, {}

    def success(self, sim, data, info):
        raise NotImplementedError(f"task {self.name!r} must implement success(sim, data, info)")

    def privileged(self, sim, data, info) -> dict:
        return {}

    @property
    def episode_steps(self) -> int:
        from envs.g1 import CTRL_DT

        return int(round(self.episode_seconds / CTRL_DT))

    def __repr__(self):
        return f"{type(self).__name__}(name={self.name!r})"


def register_task(cls):
    """Class decorator: add a Task subclass to the registry under ``cls.name``."""
    if not cls.name:
        raise ValueError(f"{cls.__name__} must set a non-empty `name` to be registered")
    if cls.name in _REGISTRY and _REGISTRY[cls.name] is not cls:
        raise ValueError(f"task name {cls.name!r} registered twice ({_REGISTRY[cls.name].__name__}, {cls.__name__})")
    _REGISTRY[cls.name] = cls
    return cls


@functools.lru_cache(maxsize=1)
def _discover() -> tuple[str, ...]:
    """Import every module of envs.tasks so their @register_task decorators run."""
    import envs.tasks as pkg

    errors = []
    for mod in pkgutil.iter_modules(pkg.__path__):
        if mod.name in _NOT_TASK_MODULES or mod.name.startswith("_"):
            continue
        try:
            importlib.import_module(f"envs.tasks.{mod.name}")
        except ImportError as e:  # a task with a missing optional dependency should not hide the others
            errors.append(f"{mod.name}: {e}")
    return tuple(errors)


def list_tasks() -> list[str]:
    """Names of all registered tasks (sorted)."""
    _discover()
    return sorted(_REGISTRY)


def get_task(name: str) -> Task:
    """A fresh task instance by name; unknown names raise a KeyError listing the available tasks."""
    _discover()
    if name not in _REGISTRY:
        raise KeyError(f"unknown task {name!r}; available tasks: {', '.join(sorted(_REGISTRY)) or '(none)'}"
                       f" (tasks live in envs/tasks/<name>.py and register with @register_task)")
    return _REGISTRY[name]()


# ------------------------------------------------------------------------------------- compiled sim
@dataclasses.dataclass(frozen=True)
class SimModel:
    """A compiled task scene: the C model, robot addresses, the task instance (with its ids)."""

    task: Task
    model: object  # mujoco.MjModel
    robot: object  # envs.g1.RobotIndex
    qpos0: np.ndarray  # default qpos: robot standing, objects at their spec poses
    nmocap: int


def build_sim(task: Task, options=None) -> SimModel:
    """Robot + floor + the task's scene, compiled; ``task.setup`` is called with the model."""
    from envs import g1

    options = options or g1.RobotOptions()
    spec = g1.build_robot_spec(options)
    g1.add_floor(spec)
    task.build_scene(spec)
    g1.exclude_static_pairs(spec)  # contacts between never-moving bodies: no force, but MJX would carry them
    model = spec.compile()
    index = g1.robot_index(model)
    task.setup(model)
    return SimModel(task=task, model=model, robot=index, qpos0=g1.default_qpos(model, index),
                    nmocap=int(model.nmocap))


def body_id(model, name: str) -> int:
    import mujoco

    i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if i < 0:
        raise KeyError(f"body {name!r} not in the task scene")
    return int(i)


def free_qpos_adr(model, body_name: str) -> int:
    """qpos address of the free joint of ``body_name`` (7 values: xyz, quat wxyz)."""
    b = body_id(model, body_name)
    j = int(model.body_jntadr[b])
    if j < 0:
        raise KeyError(f"body {body_name!r} has no joint (add a free joint to randomise it)")
    return int(model.jnt_qposadr[j])


def mocap_id(model, body_name: str) -> int:
    b = body_id(model, body_name)
    m = int(model.body_mocapid[b])
    if m < 0:
        raise KeyError(f"body {body_name!r} is not a mocap body (set mocap=True to randomise a static prop)")
    return m
