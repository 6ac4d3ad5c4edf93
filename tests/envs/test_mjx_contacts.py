"""envs.mjx_contacts: MJX-JAX's box-box colliders pad with repeated points; installed, each point counts once.

A small pad box on a large one, three ways: one corner in (C MuJoCo: 1 contact), one edge in (2) and
flat (4). Raw MJX-JAX ``box_box`` returns 4 contacts every time; through ``mjx.forward`` with the patch
installed the active contacts are C's count at distinct points, and the flat case is unchanged."""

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

XML = """<mujoco><worldbody><geom name="base" type="box" size="0.1 0.1 0.02"/>
<body pos="0 0 {z}" euler="{ex} {ey} 0"><freejoint/><geom name="pad" type="box" size="0.03 0.01 0.005"/></body>
</worldbody></mujoco>"""
# (euler x, euler y in degrees, height): corner, edge and face of the pad in the base's top face
POSES = {"corner": (20, 30, 0.036, 1), "edge": (0, 30, 0.033, 2), "face": (0, 0, 0.0245, 4)}


def _model(name):
    ex, ey, z, _ = POSES[name]
    m = mujoco.MjModel.from_xml_string(XML.format(ex=ex, ey=ey, z=z))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    return m, d


@pytest.fixture(scope="module")
def forward():
    mjx_contacts.install()
    assert mjx_contacts.installed()
    return jax.jit(mjx.forward)


@pytest.mark.parametrize("name", list(POSES))
def test_raw_box_box_pads_with_repeats(name):
    """The upstream behaviour the patch exists for (if this fails, mujoco-mjx changed: revisit the patch)."""
    m, d = _model(name)
    assert d.ncon == POSES[name][3]
    mx = mjx.put_model(m)
    dx = jax.jit(mjx.kinematics)(mx, mjx.put_data(m, d))
    key = collision_driver.FunctionKey((GeomType.BOX, GeomType.BOX), (-1, -1), 3)
    dist, pos, _ = collision_convex.box_box(mx, dx, key, np.array([[0, 1]]))
    dist, pos = np.asarray(dist), np.asarray(pos)
    assert (dist < 0).sum() == 4
    assert len({tuple(p) for p in pos[dist < 0]}) == POSES[name][3]


@pytest.mark.parametrize("name", list(POSES))
def test_installed_counts_each_point_once(forward, name):
    m, d = _model(name)
    out = forward(mjx.put_model(m), mjx.put_data(m, d))
    c = out._impl.contact
    active = np.asarray(c.dist) < 0
    pos = np.asarray(c.pos)[active]
    assert active.sum() == d.ncon == POSES[name][3]
    assert len({tuple(p) for p in pos}) == active.sum()
    if name != "corner":  # MJX-JAX's corner depth is its own approximation (6.9 vs C's 5.6 mm)
        np.testing.assert_allclose(np.sort(np.asarray(c.dist)[active]), np.sort(d.contact.dist[:d.ncon]), atol=1e-5)


def test_unique_points_keeps_distinct_and_inactive():
    p = jnp.array([[0.0, 0, 0], [1, 0, 0], [0, 0, 0], [1, 0, 0],  # block 0: two points, each twice
                   [2, 0, 0], [2, 0, 0], [3, 0, 0], [2, 0, 0]])  # block 1: first copy inactive
    dist = jnp.array([-1e-3, -2e-3, -1e-3, -2e-3, 1.0, -3e-3, -4e-3, -3e-3])
    out = np.asarray(mjx_contacts.unique_points(dist, p, 4))
    inactive = mjx_contacts.INACTIVE_DIST
    want = np.asarray(dist).copy()
    want[[2, 3, 7]] = inactive
    np.testing.assert_array_equal(out, want)
    # distinct points: bit-identical
    q = jnp.arange(24.0).reshape(8, 3)
    np.testing.assert_array_equal(np.asarray(mjx_contacts.unique_points(dist, q, 4)), np.asarray(dist))


def test_install_is_idempotent():
    mjx_contacts.install()
    fn = collision_driver._COLLISION_FUNC[(GeomType.BOX, GeomType.BOX)]
    mjx_contacts.install()
    assert collision_driver._COLLISION_FUNC[(GeomType.BOX, GeomType.BOX)] is fn
    assert fn.raw is collision_convex.box_box and fn.ncon == 4  # wrapped once, not a wrapper of a wrapper


def test_env_installs_it(monkeypatch):
    """``Env`` (MJX-JAX physics) installs the patch before it builds its MJX model."""
    from envs.env import Env

    for types, fn in list(collision_driver._COLLISION_FUNC.items()):
        monkeypatch.setitem(collision_driver._COLLISION_FUNC, types, getattr(fn, "raw", fn))
    assert not mjx_contacts.installed()
    Env("pnp_bottle")
    assert mjx_contacts.installed()


def test_contact_check_report():
    """envs.contact_check on the three pad poses: same pair on both engines, no repeats once installed,
    and the corner's depth difference (MJX-JAX's own approximation) reported."""
    from envs import contact_check

    models = [_model(n) for n in POSES]
    m = models[0][0]
    datas = []
    for _, d in models:  # one model (the pose lives in qpos), three states
        dd = mujoco.MjData(m)
        dd.qpos[:] = d.qpos
        datas.append(dd)
    r = contact_check.compare(m, datas, batch=4)
    assert r["states"] == 3
    s = r["pairs"]["base|pad"]
    assert (s["c_states"], s["mjx_states"], s["missed"], s["extra"], s["repeats"]) == (3, 3, 0, 0, 0)
    assert 1.0 < s["depth_diff_mm"] < 1.5
    assert "base|pad" in contact_check.table(r)


def test_contact_check_counts_repeats():
    from envs import contact_check

    names = ["a", "b", "c"]
    geom = np.array([[0, 1], [0, 1], [0, 2], [1, 2]])
    dist = np.array([-1e-3, -1e-3, -2e-3, 1.0])
    pos = np.array([[0.0, 0, 0], [0, 0, 0], [0, 0, 0], [1, 1, 1]])
    pairs, rep = contact_check._pairs_mjx(geom, dist, pos, names)
    assert pairs == {("a", "b"): -1e-3, ("a", "c"): -2e-3} and rep == {("a", "b")}


def test_box_depth_is_opt_in(monkeypatch):
    """``install()`` leaves MJX-JAX's box-box depth alone; ``install(box_depth=True)`` measures it along the
    normal (envs.mjx_box_depth): the corner pose then gets C's depth, here and in envs.contact_check."""
    from envs import contact_check
    from envs.mjx_box_depth import box_box_measured

    monkeypatch.setitem(collision_driver._COLLISION_FUNC, (GeomType.BOX, GeomType.BOX),
                        collision_driver._COLLISION_FUNC[(GeomType.BOX, GeomType.BOX)])  # restored after
    mjx_contacts.install()
    assert not mjx_contacts.box_depth_installed()
    mjx_contacts.install(box_depth=True)
    assert mjx_contacts.box_depth_installed() and mjx_contacts.installed()
    fn = collision_driver._COLLISION_FUNC[(GeomType.BOX, GeomType.BOX)]
    assert fn.raw is box_box_measured and fn.unique_points  # under the repeated-point filter
    mjx_contacts.install()  # a later default install keeps it
    assert collision_driver._COLLISION_FUNC[(GeomType.BOX, GeomType.BOX)] is fn

    m, d = _model("corner")  # raw MJX-JAX: 1.3 mm deeper than C (test_contact_check_report)
    r = contact_check.compare(m, [d], batch=4)  # traces mjx.forward anew, with the table as it is now
    assert r["pairs"]["base|pad"]["depth_diff_mm"] < 1e-3
