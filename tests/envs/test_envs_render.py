"""JAX ray-cast renderer on C MuJoCo data: shapes, depth, pixels change when the robot moves."""

import jax
import mujoco
import numpy as np
import pytest

from envs.render import Renderer, View
from envs.tasks.base import build_sim, get_task


def _view(d):
    return View(d.cam_xpos.copy(), d.cam_xmat.copy(), d.geom_xpos.copy(), d.geom_xmat.copy())


def test_pixels_change_when_robot_moves():
    sim = build_sim(get_task("kick_soccer"))
    m, d = sim.model, mujoco.MjData(sim.model)
    d.qpos[:] = sim.qpos0
    mujoco.mj_forward(m, d)
    r = Renderer.create(m, 32, 24)
    render = jax.jit(r.render)
    rgb0, depth0 = render(_view(d))
    assert rgb0.shape == (24, 32, 3) and rgb0.dtype == np.uint8 and depth0.shape == (24, 32)
    assert 0.3 < float(depth0.min()) < float(depth0.max()) <= 20.0
    assert np.asarray(rgb0).std() > 5  # not a flat image: floor checker, ball, sky
    a = sim.robot.free_qpos
    d.qpos[a + 3:a + 7] = [np.cos(0.3), 0, 0, np.sin(0.3)]  # turn the robot 0.6 rad
    mujoco.mj_forward(m, d)
    rgb1, _ = render(_view(d))
    changed = np.mean(np.any(np.asarray(rgb0) != np.asarray(rgb1), axis=-1))
    assert changed > 0.2, changed
    # batched rendering gives the same frames
    both = jax.tree_util.tree_map(lambda x, y: np.stack([x, y]), _view(d), _view(d))
    rgbb, _ = r.render_batch(both, batch=1)
    np.testing.assert_array_equal(np.asarray(rgbb[0]), np.asarray(rgb1))


def test_unknown_camera_raises():
    with pytest.raises(KeyError, match="camera"):
        Renderer.create(build_sim(get_task("kick_soccer")).model, 8, 8, camera="nope")
