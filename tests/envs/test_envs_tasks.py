"""Task semantics on C MuJoCo (same reset / controller / predicates as the MJX env): experts vs random.

Root assist 1.0 (the default of ControllerConfig and of the tiny eval preset)."""

import jax
import numpy as np
import pytest

from envs import tokenizer as tok
from envs.cpu_sim import rollout_cpu
from envs.env import Env
from envs.experts import common
from envs.tasks.base import get_task, list_tasks

N = 20


@pytest.fixture(scope="module")
def params():
    return tok.load()


def test_registry():
    assert {"kick_soccer", "pnp_bottle"} <= set(list_tasks())
    assert get_task("kick_soccer").prompt == "Kick the soccer into the goal net."
    assert get_task("pnp_bottle").prompt == "Pick the bottle and place it in the basket."
    with pytest.raises(KeyError, match="unknown task 'no_such_task'.*kick_soccer"):
        get_task("no_such_task")


@pytest.mark.parametrize("name", ["kick_soccer", "pnp_bottle"])
def test_expert_solves_and_random_does_not(name, params):
    import importlib

    env = Env(name)
    expert = importlib.import_module(f"envs.experts.{name}").policy
    st = rollout_cpu(env, expert, params, jax.random.PRNGKey(11), N)
    rate = float(np.mean(np.asarray(st.success)))
    assert rate >= 0.8, f"{name} expert success {rate:.2f}"
    assert not np.any(np.asarray(st.nan))
    st_r = rollout_cpu(env, common.random_token_policy, params, jax.random.PRNGKey(12), N)
    rate_r = float(np.mean(np.asarray(st_r.success)))
    assert rate_r <= 0.1, f"{name} random-token success {rate_r:.2f}"
