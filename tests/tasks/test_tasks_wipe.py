"""Wipe Board's success rule requires real wiping: a patch counts only when pressed in AND dragged along
the board; random tokens in front of the board do not clean it, the scripted expert does (C MuJoCo)."""

from __future__ import annotations

import functools

import jax
import numpy as np
import pytest

from envs.env import Env
from envs.experts import measure
from envs.tasks import wipe_board as wbt


@functools.cache
def _env():
    return Env("wipe_board")


def test_wiped_needs_press_and_drag():
    """Pressed-only or dragged-only patches are not wiped; the predicate reads qpos only."""
    env = _env()
    task = env.task
    qpos, _, mp, mq, info = env.reset_arrays(jax.random.PRNGKey(0))

    class D:  # the array fields the predicate reads
        def __init__(self, q):
            self.qpos = np.asarray(q)

    q = np.asarray(qpos).copy()
    assert not bool(task.success(env.sim, D(q), info))
    pressed = q.copy()
    pressed[task.ink_qpos] = wbt.PRESS_TRAVEL  # knocked flat, never dragged: the old rule's "wiped"
    assert float(task.coverage(D(pressed))) == 0.0 and not bool(task.success(env.sim, D(pressed), info))
    dragged = q.copy()
    dragged[task.ink_drag_qpos] = -0.03  # slid sideways without pressure
    assert float(task.coverage(D(dragged))) == 0.0
    both = pressed.copy()
    both[task.ink_drag_qpos] = -0.03
    assert float(task.coverage(D(both))) == 1.0 and bool(task.success(env.sim, D(both), info))
    both[task.ink_drag_qpos[:2]] = 0.0  # 13 of 15 < 90 %
    assert not bool(task.success(env.sim, D(both), info))


@pytest.mark.parametrize("kind,n", [("random", 3), ("expert", 2)])
def test_random_tokens_do_not_wipe_the_expert_does(kind, n):
    # seeds 1000.. (the README measurement's first resets); a full episode each
    res, state = measure.run("wipe_board", n, seed=1000, kind=kind)
    cov = np.asarray(jax.vmap(_env().task.coverage)(state.data))
    if kind == "random":
        # random arm motion does press and drag a few patches (the slides only go one way, so drags add
        # up), but it does not clean the board: 0/100 resets reach 90 % (README eval section)
        assert res["success"] == 0, res
        assert cov.mean() < 0.6, cov
    else:
        # the expert wipes most of the board in every episode (its measured success rate is in the README)
        assert cov.min() >= 0.8, cov
        assert res["fell"] == 0 and res["nan"] == 0
