"""envs.mjx_capsule_box: MJX-JAX drops the capsule-box contact when the capsule's axis runs just past a
face's edge; the filled collider gives C MuJoCo's contacts there and MJX-JAX's own everywhere else.

The scene is PnP Bottle's grasp in miniature: the bottle's capsule (r 28 mm, half-length 60 mm) along a
finger pad's edge (box 30 x 6 x 18 mm half-sizes), as ``envs.contact_check`` found it."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_convex, collision_driver
from mujoco.mjx._src.types import GeomType

from envs import mjx_contacts
from envs.mjx_capsule_box import INACTIVE_DIST, capsule_box_filled

XML = """<mujoco><worldbody><geom name="pad" type="box" size="0.03 0.006 0.018"/>
<body><freejoint/><geom name="bottle" type="capsule" size="0.028 0.06"/></body></worldbody></mujoco>"""
KEY = collision_driver.FunctionKey((GeomType.CAPSULE, GeomType.BOX), (-1, -1), 3)
PAIR = np.array([[1, 0]])  # (capsule, box): the order MJX-JAX's table uses
AXIS = np.array([-0.018, 0.006, 1.0]) / np.linalg.norm([-0.018, 0.006, 1.0])  # the measured grasp's axis


def _quat_z_to(axis):
    """Quaternion turning +z onto ``axis``."""
    z = np.array([0.0, 0.0, 1.0])
    v = np.cross(z, axis)
    s = np.linalg.norm(v)
    if s < 1e-12:
        return np.array([1.0, 0, 0, 0]) if axis[2] > 0 else np.array([0.0, 1, 0, 0])
    angle = np.arctan2(s, z @ axis)
    return np.r_[np.cos(angle / 2), np.sin(angle / 2) * v / s]


@pytest.fixture(scope="module")
def scene():
    m = mujoco.MjModel.from_xml_string(XML)
    mx = mjx.put_model(m)
    dx = mjx.put_data(m, mujoco.MjData(m))

    @jax.jit
    def collide(qpos):  # (B, 7) -> raw and filled (dist (B, 2), pos (B, 2, 3))
        def one(q):
            d = mjx.kinematics(mx, dx.replace(qpos=q))
            raw = collision_convex.capsule_convex(mx, d, KEY, PAIR)
            filled = capsule_box_filled(mx, d, KEY, PAIR)
            return raw[0], raw[1], filled[0], filled[1]
        return jax.vmap(one)(qpos)

    def c_contacts(q):
        d = mujoco.MjData(m)
        d.qpos[:] = q
        mujoco.mj_forward(m, d)
        return d.contact.dist[:d.ncon].copy(), d.contact.pos[:d.ncon].copy()

    return collide, c_contacts


def _grasp_qpos(x):
    """The capsule's centre at ``x`` along the pad's long axis (its face edge is at x = 0.030)."""
    return np.r_[x, -0.0313, -0.0213, _quat_z_to(AXIS)]


def test_raw_misses_past_the_edge_and_filled_gives_c_contacts(scene):
    collide, c_contacts = scene
    past = [0.0308, 0.032, 0.034]  # axis 0.8-4 mm past the edge: raw MJX-JAX finds nothing
    inside = [0.0295, 0.028]  # axis over the face: raw MJX-JAX's two face contacts
    q = np.stack([_grasp_qpos(x) for x in past + inside])
    raw_d, raw_p, d, p = map(np.asarray, collide(jnp.asarray(q, jnp.float32)))
    for i, x in enumerate(past + inside):
        cd, cp = c_contacts(q[i])
        assert len(cd) == 2 and (cd < -2e-3).all(), (x, cd)  # C MuJoCo: two contacts, ~2.4-2.9 mm deep
        if x in past:  # the upstream fault (if this fails, mujoco-mjx changed: revisit the filled collider)
            assert (raw_d[i] >= INACTIVE_DIST).all(), (x, raw_d[i])
        else:  # where MJX-JAX has contacts they are kept bit for bit
            np.testing.assert_array_equal(d[i], raw_d[i])
            np.testing.assert_array_equal(p[i], raw_p[i])
        order = np.argsort(cd)
        np.testing.assert_allclose(np.sort(d[i]), cd[order], atol=2e-5, err_msg=str(x))
        np.testing.assert_allclose(p[i][np.argsort(d[i])], cp[order], atol=3e-4, err_msg=str(x))


# (box half-sizes, capsule radius and half-length, poses): PnP Bottle's bottle on a finger pad (half of
# the poses near-parallel to a box axis: the line-contact case), toss_garbage's shin on the can's wall
GEOMETRIES = {"pad": ((0.03, 0.006, 0.018), (0.028, 0.06), 1500), "wall": ((0.006, 0.152, 0.2), (0.045, 0.11), 6000)}


@pytest.mark.parametrize("name", list(GEOMETRIES))
def test_random_poses_against_c_mujoco(name):
    """Random capsule poses around the box: raw MJX-JAX misses some of C's shallow penetrating pairs
    (< 5 mm), the filled collider none; it adds no contact C lacks, the contacts it fills have C's deepest
    depth, and wherever raw MJX-JAX has a penetrating contact nothing changes."""
    box, (radius, half), n = GEOMETRIES[name]
    m = mujoco.MjModel.from_xml_string(
        XML.replace('size="0.03 0.006 0.018"', 'size="{} {} {}"'.format(*box))
        .replace('size="0.028 0.06"', f'size="{radius} {half}"'))
    mx, dx = mjx.put_model(m), mjx.put_data(m, mujoco.MjData(m))
    rng = np.random.default_rng(0)
    q = np.zeros((n, 7))
    for i in range(n):
        if name == "pad" and i % 2:
            axis = np.eye(3)[rng.integers(3)] + rng.normal(scale=0.05, size=3)
            quat = _quat_z_to(axis / np.linalg.norm(axis))
        else:
            quat = rng.normal(size=4)
            quat /= np.linalg.norm(quat)
        reach = 0.03 if name == "pad" else radius + 0.7 * half
        q[i] = np.r_[rng.uniform(-1, 1, 3) * (np.array(box) + reach), quat]

    def one(qpos):
        d = mjx.kinematics(mx, dx.replace(qpos=qpos))
        return collision_convex.capsule_convex(mx, d, KEY, PAIR)[0], capsule_box_filled(mx, d, KEY, PAIR)[0]

    raw, filled = map(np.asarray, jax.jit(jax.vmap(one))(jnp.asarray(q, jnp.float32)))
    d = mujoco.MjData(m)
    c_min = np.zeros(n)
    for i in range(n):
        d.qpos[:] = q[i]
        mujoco.mj_forward(m, d)
        c_min[i] = d.contact.dist[:d.ncon].min() if d.ncon else INACTIVE_DIST
    raw_min, min_ = raw.min(1), filled.min(1)
    shallow = (c_min < -1e-4) & (c_min > -5e-3)
    raw_miss, miss = shallow & (raw_min >= 0), shallow & (min_ >= 0)
    assert shallow.sum() > 80 and raw_miss.sum() >= 3, (shallow.sum(), raw_miss.sum())
    assert miss.sum() == 0, (miss.sum(), raw_miss.sum())
    changed = (raw_min >= 0) & (min_ < 0)
    assert not (changed & (c_min > 1e-4)).any()  # nothing filled where C has no contact
    np.testing.assert_allclose(min_[changed], c_min[changed], atol=2e-5)
    penetrating = raw_min < 0
    np.testing.assert_array_equal(filled[penetrating], raw[penetrating])


def test_install_puts_it_in_the_table():
    mjx_contacts.install()
    for key in mjx_contacts.CAPSULE_CONVEX_KEYS:
        fn = collision_driver._COLLISION_FUNC[key]
        assert fn.raw is capsule_box_filled and fn.ncon == 2
    assert mjx_contacts.installed()
