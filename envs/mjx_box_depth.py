"""Box-box contact depth on MJX-JAX, measured along the contact normal as C MuJoCo does.

mujoco-mjx 3.17's ``box_box`` finds the separating axis (a face normal of either box, or the cross product
of two edges) and then builds its contact manifold on a *reference face*. It picks that face by the axis'
sign, not by which box the axis belongs to. When the winning axis is a face normal of box A but the sign
selects box B, B's face most aligned with the axis becomes the reference, and each point's penetration is
measured along *that face's* normal: the depth along the contact normal divided by the cosine between the
two. A finger pad's corner pressed into a box face comes out too deep: 6.9 mm against C MuJoCo's 5.6 mm
(pad tilted 20 / 30 degrees), 17.0 against 10.7 mm at 35 / 40 degrees. Over random box-box overlaps the
deepest point is off by 0.40 mm on average and by up to 3.7 mm (below); on the expert rollouts, a finger pad on
do_laundry's door panel was up to 5 mm deeper than on C. The normals, positions and number of points
stay MJX-JAX's own (they differ from C's in other ways, README); this module changes only the depth.

``box_box_measured`` keeps MJX-JAX's contacts and replaces each active contact's depth:

* face contacts (the normal is a face normal of box A): a point on the other box's face gets its
  distance to A's face plane along the normal, which is C's per-point depth; a point on A's face keeps
  MJX-JAX's depth, which is already measured along the normal there.
* edge-edge contacts (one point, normal = the two edges' cross product): the two boxes' overlap along
  the normal (the separating-axis distance), which is C's edge-edge depth. No point gets a depth beyond
  that overlap (it bounds MJX-JAX's face manifold on a near-face edge axis too).

Measured against C MuJoCo over 901 random overlapping box pairs (the generator of
``tests/envs/test_mjx_box_depth.py`` with 1000 draws): |deepest depth - C| mean 0.396 -> 0.003 mm, 99th
percentile 2.18 -> 0.045 mm, largest 3.66 -> 1.12 mm; more than 0.1 mm off in 464 -> 6 pairs (where the
normal is an edge axis and C and MJX-JAX pick different features). ``envs.mjx_contacts.install(box_depth=True)``
puts it in MJX-JAX's function table for (box, box), under the repeated-point filter. It is opt-in: on the
expert rollouts the contacts then match C's to 0.08 mm (``envs.contact_check --box-depth``), yet the
experts succeed less often on MJX-JAX with it (161 / 180 against 172 without, 171 on C).
"""

from __future__ import annotations

import jax.numpy as jnp
from mujoco.mjx._src import collision_convex

FACE_COS = 1.0 - 1e-5  # |cos| between the contact normal and a box axis above which it is a face normal


def _local(mat, v):
    """World vectors (C, 3) in the boxes' frames (C, 3, 3) -> (C, 3)."""
    return jnp.einsum("cji,cj->ci", mat, v)


def _reach(mat, half, n):
    """Half extent of each box along unit ``n``: (C,)."""
    return jnp.sum(half * jnp.abs(_local(mat, n)), axis=-1)


def _is_face_normal(mat, n):
    """Whether ``n`` (C, 3) is along one of the box axes (C, 3, 3): (C,) bool."""
    return jnp.max(jnp.abs(_local(mat, n)), axis=-1) > FACE_COS


def depth_along_normal(dist, pos, frame, xpos, xmat, size, geom, ncon: int):
    """Box-box contact distances measured along the contact normal (see the module docstring).

    dist (P * ncon,), pos (P * ncon, 3), frame (P * ncon, 3, 3) as MJX-JAX's ``box_box`` returns them for
    ``geom`` (P, 2); xpos (ngeom, 3), xmat (ngeom, 3, 3), size (ngeom, 3). Returns the new dist: inactive
    slots (dist >= 0) are unchanged, active ones get the depth along ``frame[:, 0]``."""
    g = jnp.repeat(geom, ncon, axis=0)  # (C, 2)
    n = frame[:, 0]  # from geom 1 towards geom 2
    c1, m1, h1 = xpos[g[:, 0]], xmat[g[:, 0]], size[g[:, 0]]
    c2, m2, h2 = xpos[g[:, 1]], xmat[g[:, 1]], size[g[:, 1]]
    along = jnp.sum(pos * n, -1)
    top1 = jnp.sum(c1 * n, -1) + _reach(m1, h1, n)  # box 1's face plane towards box 2
    bottom2 = jnp.sum(c2 * n, -1) - _reach(m2, h2, n)  # box 2's face plane towards box 1
    # A face contact's point lies on the reference face. On the face whose normal is n, MJX-JAX's own
    # depth is already along n; on the other box's (tilted) face, the depth is the point's distance to
    # the face plane of the box whose normal n is.
    on_tilted_2 = _is_face_normal(m1, n) & (jnp.abs(top1 - along) > 1e-6)
    on_tilted_1 = _is_face_normal(m2, n) & (jnp.abs(along - bottom2) > 1e-6) & ~on_tilted_2
    depth = jnp.where(on_tilted_2, top1 - along, jnp.where(on_tilted_1, along - bottom2, -dist))
    # No point penetrates further along n than the boxes overlap along n (their separating-axis
    # distance): that bounds MJX-JAX's depths on a near-face edge axis, and it is the depth of an
    # edge-edge contact (one point, the normal is no face normal).
    overlap = top1 - bottom2
    active = dist < 0
    single = jnp.repeat(jnp.sum(active.reshape(-1, ncon), axis=-1) == 1, ncon)
    edge = single & ~_is_face_normal(m1, n) & ~_is_face_normal(m2, n)
    depth = jnp.where(edge, overlap, jnp.minimum(depth, overlap))
    return jnp.where(active, -depth, dist)


def box_box_measured(m, d, key, geom):
    """MJX-JAX's box-box collider with every active contact's depth measured along its normal."""
    dist, pos, frame = collision_convex.box_box(m, d, key, geom)
    ncon = collision_convex.box_box.ncon
    return depth_along_normal(dist, pos, frame, d.geom_xpos, d.geom_xmat, m.geom_size, jnp.asarray(geom), ncon), \
        pos, frame


box_box_measured.ncon = collision_convex.box_box.ncon
