"""envs.mjx_box_depth: box-box depths on MJX-JAX against C MuJoCo over random overlapping box pairs.

Each case is a box of random size and orientation pushed 0-6 mm into a larger box's top face at a random
place (sometimes across its edge). C MuJoCo's deepest contact depth is the reference; raw MJX-JAX
``box_box`` measures a tilted box's corner along the wrong face normal, ``box_box_measured`` along the
contact normal."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_convex, collision_driver
from mujoco.mjx._src.types import GeomType

from envs.mjx_box_depth import box_box_measured

XML = """<mujoco><worldbody><geom name="base" type="box" size="0.1 0.1 0.02"/>
<body><freejoint/><geom name="pad" type="box" size="0.03 0.01 0.005"/></body></worldbody></mujoco>"""
KEY = collision_driver.FunctionKey((GeomType.BOX, GeomType.BOX), (-1, -1), 3)
PAIR = np.array([[0, 1]])
N_CASES = 300


def _random_rotation(rng, i):
    if i % 3 == 0:  # every third case nearly flat: face-face manifolds with 2-4 points
        angle, axis = rng.uniform(0, 0.3), rng.normal(size=3)
        return np.r_[np.cos(angle / 2), np.sin(angle / 2) * axis / np.linalg.norm(axis)]
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


@pytest.fixture(scope="module")
def collide():
    """jitted (mjx.Model, mjx.Data) -> (raw MJX-JAX box-box dist (4,), measured dist (4,)); compiled once."""

    @jax.jit
    def fn(mx, dx):
        dx = mjx.kinematics(mx, dx)
        raw = collision_convex.box_box(mx, dx, KEY, PAIR)[0]
        return raw, box_box_measured(mx, dx, KEY, PAIR)[0]

    return fn


@pytest.fixture(scope="module")
def cases(collide):
    """[(C's deepest depth, raw MJX-JAX deepest, measured deepest, C's contact count)] in metres."""
    m = mujoco.MjModel.from_xml_string(XML)
    mx = mjx.put_model(m)
    rng = np.random.default_rng(0)
    out = []
    for i in range(N_CASES):
        m.geom_size[0] = rng.uniform([0.02, 0.02, 0.005], [0.12, 0.12, 0.05])
        m.geom_size[1] = rng.uniform([0.005, 0.005, 0.003], [0.04, 0.03, 0.02])
        d = mujoco.MjData(m)
        d.qpos[3:7] = _random_rotation(rng, i)
        mujoco.mj_kinematics(m, d)
        lowest = (np.abs(d.geom_xmat[1].reshape(3, 3)) @ m.geom_size[1])[2]
        xy = rng.uniform(-m.geom_size[0][:2] * 1.1, m.geom_size[0][:2] * 1.1)
        d.qpos[:3] = [xy[0], xy[1], m.geom_size[0][2] + lowest - rng.uniform(0, 0.006)]
        mujoco.mj_forward(m, d)
        if d.ncon == 0:
            continue
        fresh = mujoco.MjData(m)
        fresh.qpos[:] = d.qpos
        raw, measured = collide(mx.replace(geom_size=jnp.asarray(m.geom_size)), mjx.put_data(m, fresh))
        raw, measured = np.asarray(raw), np.asarray(measured)
        assert (raw < 0).any(), f"case {i}: MJX-JAX found no contact where C has {d.ncon}"
        assert np.array_equal(raw >= 0, measured >= 0), f"case {i}: the set of active contacts changed"
        out.append((d.contact.dist[:d.ncon].min(), raw.min(), measured.min(), d.ncon))
    assert len(out) > 0.8 * N_CASES
    return np.array(out)


def test_raw_box_box_corner_depth_is_off(cases):
    """The upstream fault the module exists for (if this fails, mujoco-mjx changed: revisit the patch)."""
    err = np.abs(cases[:, 1] - cases[:, 0])
    assert err.mean() > 2e-4 and err.max() > 2e-3
    assert (err > 1e-4).mean() > 0.3  # more than 0.1 mm off in a third of the cases


def test_measured_depth_matches_c(cases):
    err = np.abs(cases[:, 2] - cases[:, 0])
    assert err.mean() < 2e-5, f"mean |depth - C| {err.mean() * 1e3:.3f} mm"
    assert np.percentile(err, 99) < 2e-4, f"99th percentile {np.percentile(err, 99) * 1e3:.3f} mm"
    assert (err > 1e-4).mean() < 0.02
    single = cases[:, 3] == 1  # corners and edges: one C contact
    assert single.sum() > 50 and np.median(err[single]) < 1e-6


def test_flat_face_contacts_unchanged(collide):
    """A pad lying flat on the base (4 contacts, the reference face is the contact normal's): the measured
    depths equal MJX-JAX's own and C's."""
    m = mujoco.MjModel.from_xml_string(XML)
    d = mujoco.MjData(m)
    d.qpos[:3] = [0.01, -0.02, 0.0245]
    mujoco.mj_forward(m, d)
    fresh = mujoco.MjData(m)
    fresh.qpos[:] = d.qpos
    raw, measured = (np.asarray(x) for x in collide(mjx.put_model(m), mjx.put_data(m, fresh)))
    assert d.ncon == 4 and (raw < 0).sum() == 4
    np.testing.assert_allclose(measured, raw, atol=1e-7)
    np.testing.assert_allclose(np.sort(measured), np.sort(d.contact.dist[:4]), atol=1e-6)
