"""Controllers: token controller targets / root assist, hierarchical interface, SONIC-shaped MLP shapes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs import controller as ctl
from envs import g1
from envs import tokenizer as tok
from envs import tokenizer_motions as tm
from envs.experts import common


@pytest.fixture(scope="module")
def controller():
    return ctl.TokenController(tok.load())


def test_token_controller_tracks_encoded_pose(controller):
    frames = common.gait_frames(0, 5, 0.0, 0.0, 0.0)
    frames = frames.at[:, 6 + 25].set(1.2)  # right elbow bent in the reference
    token = tok.encode(controller.params, frames)
    action = jnp.concatenate([token, jnp.array([1.0, 0.0])])
    qpos = jnp.zeros(7).at[2].set(g1.DEFAULT_HEIGHT).at[3].set(1.0)
    q_t, fingers, cs = controller.update(ctl.init_state(qpos), action, qpos, jnp.zeros(29))
    assert abs(float(q_t[25]) - 1.2) < 0.1 and abs(float(q_t[3]) - g1.DEFAULT_POSE[3]) < 0.1
    np.testing.assert_allclose(fingers, [g1.GRIPPER_MAX] * 2 + [0, 0], atol=1e-6)  # left open, right closed
    # root assist: zero at assist=0, restoring (upward) when the pelvis sags
    low = qpos.at[2].set(0.6)
    w = controller.assist_wrench(cs, low, jnp.zeros(6))
    assert float(w[2]) > 0
    zero = ctl.TokenController(controller.params, ctl.ControllerConfig(assist=0.0))
    assert float(jnp.abs(zero.assist_wrench(cs, low, jnp.zeros(6))).max()) == 0.0
    with pytest.raises(ValueError, match="66"):
        controller.update(ctl.init_state(qpos), jnp.zeros(64), qpos, jnp.zeros(29))


def test_hierarchical_interface_legs_from_gait():
    upper = jnp.asarray(g1.DEFAULT_POSE[12:])
    base = jnp.array([0.4, 0.0, 0.0, g1.DEFAULT_HEIGHT, 0.0, 0.0])
    cs = ctl.init_state(jnp.zeros(7).at[3].set(1.0))
    frames = []
    for _ in range(20):
        f, grip, cs = ctl.hierarchical_targets(cs, jnp.concatenate([upper, base, jnp.ones(2)]))
        frames.append(f)
    legs = np.stack([np.asarray(f[tm.JOINTS][:12]) for f in frames])
    assert legs[:, 0].std() > 0.02  # the gait generator swings the hips; the policy has no say
    np.testing.assert_allclose(frames[-1][tm.JOINTS][12:], upper, atol=1e-6)
    with pytest.raises(ValueError, match="25"):
        ctl.hierarchical_targets(cs, jnp.zeros(24))


def test_sonic_shaped_mlp_dimensions():
    shapes = jax.eval_shape(lambda: ctl.sonic_init(0))
    dims = [w.shape for w, _ in shapes]
    assert dims == [(994, 2048), (2048, 2048), (2048, 1024), (1024, 1024), (1024, 512), (512, 512), (512, 29)]
    out = jax.eval_shape(ctl.sonic_apply, shapes, jnp.zeros((5, 64)), jnp.zeros((5, 10, 93)))
    assert out.shape == (5, 29)
    frame = ctl.sonic_proprio(jnp.array([1.0, 0, 0, 0]), jnp.zeros(3), jnp.asarray(g1.DEFAULT_POSE),
                              jnp.zeros(29), jnp.zeros(29))
    assert frame.shape == (93,) and float(jnp.abs(frame[6:35]).max()) == 0.0
