"""MJX-JAX contact corrections: one contact per point, and the capsule-edge contact it drops.

mujoco-mjx 3.17's ``box_box`` (and ``convex_convex``, which shares its manifold code) always returns 4
contacts per overlapping pair. When the clipped face gives fewer distinct points (a pad corner on a
grip, a box edge on a face), ``_manifold_points`` picks the same point several times, and each copy
becomes its own constraint: one C MuJoCo contact turns into up to 4 identical ones, a contact 2-4x
stiffer and with 2-4x the friction capacity. (``plane_convex`` already masks its repeats; the box
manifold does not.) Measured on Lift Basket's grasp: 1-2 C contacts between a finger pad and a grip
came out as 4 MJX-JAX ones at the same position and depth, the basket's accelerations differed by up
to 2x, and the expert solved 7-10 / 20 resets on MJX-JAX against 19 / 20 on C.

``install()`` wraps every multi-contact collider in MJX-JAX's function table so that, within each
geom pair's block of contacts, a point equal to an earlier active point of the same block is made
inactive (``dist`` = 1 m, as ``plane_convex`` does). Distinct points are untouched, so pairs without
repeats give bit-identical contacts. Applied process-wide (MJX-JAX looks the table up at trace time),
idempotent, and before any ``mjx.step`` is traced: ``envs.env.Env`` calls it.

``install()`` also replaces the capsule-box and capsule-mesh collider by
``envs.mjx_capsule_box.capsule_box_filled``: the same contacts, plus the edge contact MJX-JAX drops when a
capsule's axis runs just past a face's edge (that module says when and why). ``install(box_depth=True)``
also replaces the box-box collider by ``envs.mjx_box_depth.box_box_measured``: the same contacts with
each depth measured along the contact normal (MJX-JAX measures it along a reference face's normal, too
deep for a tilted box's corner). That one is opt-in (``install`` says why).
"""

from __future__ import annotations

import jax.numpy as jnp
from mujoco.mjx._src import collision_convex, collision_driver
from mujoco.mjx._src.types import GeomType

from envs.mjx_box_depth import box_box_measured
from envs.mjx_capsule_box import capsule_box_filled

INACTIVE_DIST = 1.0  # metres: far beyond any margin, so the contact makes no constraint force
CAPSULE_CONVEX_KEYS = ((GeomType.CAPSULE, GeomType.BOX), (GeomType.CAPSULE, GeomType.MESH))
BOX_BOX = (GeomType.BOX, GeomType.BOX)


def unique_points(dist, pos, ncon: int):
    """Marks repeated points inactive within each pair's block of ``ncon`` contacts.

    dist: (P * ncon,), pos: (P * ncon, 3) as a collider returns them (pairs concatenated). Returns the new
    dist: a contact keeps its distance unless an earlier contact of the same block is active and sits at
    exactly the same position."""
    d = dist.reshape(-1, ncon)
    p = pos.reshape(-1, ncon, 3)
    active = d < INACTIVE_DIST
    same = jnp.all(p[:, :, None, :] == p[:, None, :, :], axis=-1)  # (P, i, j)
    earlier = jnp.tril(jnp.ones((ncon, ncon), bool), k=-1)  # j < i
    repeat = jnp.any(same & earlier & active[:, None, :], axis=-1)
    return jnp.where(repeat, INACTIVE_DIST, d).reshape(dist.shape)


def _unique_collider(fn):
    ncon = fn.ncon

    def collide(m, d, key, geom):
        dist, pos, frame = fn(m, d, key, geom)
        return unique_points(dist, pos, ncon), pos, frame

    collide.ncon = ncon
    collide.unique_points = True
    collide.raw = fn
    return collide


def _unwrapped_multi_contact(fn) -> bool:
    return getattr(fn, "ncon", 1) > 1 and not getattr(fn, "unique_points", False)


def _base(fn):
    return getattr(fn, "raw", fn)


def install(box_depth: bool = False) -> None:
    """Fills the capsule-edge contacts and wraps MJX-JAX's multi-contact colliders (idempotent).

    ``box_depth=True`` also measures box-box depths along the contact normal
    (``envs.mjx_box_depth``). It is opt-in: the contacts then match C MuJoCo's to 0.08 mm on the expert
    rollouts, but the experts succeed less often on MJX-JAX with it (161 / 180 against 172 without and
    171 on C; README, evaluation section), so the difference that remains lies elsewhere. A later call
    without it does not take it out again."""
    table = collision_driver._COLLISION_FUNC
    for types in CAPSULE_CONVEX_KEYS:
        if _base(table[types]) is collision_convex.capsule_convex:
            table[types] = capsule_box_filled
    if box_depth and _base(table[BOX_BOX]) is collision_convex.box_box:
        table[BOX_BOX] = box_box_measured
    for types, fn in list(table.items()):
        if _unwrapped_multi_contact(fn):
            table[types] = _unique_collider(fn)


def installed() -> bool:
    """True when every multi-contact collider of MJX-JAX drops repeated points and capsule-convex pairs
    get the filled edge contact."""
    table = collision_driver._COLLISION_FUNC
    return (not any(map(_unwrapped_multi_contact, table.values()))
            and all(_base(table[t]) is capsule_box_filled for t in CAPSULE_CONVEX_KEYS))


def box_depth_installed() -> bool:
    """True when box-box depths are measured along the contact normal (``install(box_depth=True)``)."""
    return _base(collision_driver._COLLISION_FUNC[BOX_BOX]) is box_box_measured
