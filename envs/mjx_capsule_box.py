"""Capsule against a box edge on MJX-JAX: the contact its capsule-convex collider drops.

mujoco-mjx 3.17's ``capsule_convex`` (used for capsule-box and capsule-mesh pairs) makes two kinds of
contact: *face* contacts (the capsule axis clipped to the side planes of the most-penetrated face) and one
*edge* contact (the nearest box edge). The edge contact is rejected whenever the direction from the
capsule axis to the edge lies within ~8 degrees of that face's normal ("prefer the face contact"). When
the capsule axis runs just past the face's edge, the clipping removes both face points, and the edge
contact is rejected as parallel: the pair gets **no contact at all**, although the capsule overlaps the
box by millimetres. C MuJoCo gives two contacts there. Measured on PnP Bottle's grasp: the bottle
(capsule r 28 mm) against a finger pad, its axis 0.8 mm past the pad face's edge, C -2.94 / -2.71 mm,
MJX-JAX nothing (3 of 60 grasp states of four expert rollouts, ``envs.contact_check``); 0.8 mm further
in, both engines agree.

The same happens, less often, when the capsule's end is near an edge: MJX-JAX's face point (clipped at a
side plane) says the pair is separated while C finds it 0.1-0.3 mm deep (toss_garbage, a shin against the
garbage can's wall).

``capsule_box_filled`` keeps MJX-JAX's contacts wherever one of them penetrates, bit for bit. Where none
does, it gives the nearest edge's contact instead, provided that it penetrates (the axis passes within a
radius of the edge, so the two overlap) and that the axis lies outside both faces meeting at the edge
(the edge's Voronoi region, so the edge really is the nearest feature). When the edge runs along the
capsule (within ~18 degrees) the contact is a line, and like C MuJoCo we give its two ends: the nearest
point, and the far end of the stretch of capsule axis that lies beside the edge.
``envs.mjx_contacts.install`` puts it in MJX-JAX's function table for (capsule, box) and (capsule, mesh).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from mujoco.mjx._src import collision_convex, math

INACTIVE_DIST = 1.0  # metres: what MJX-JAX writes for a contact slot it leaves empty
PARALLEL_COS = 0.95  # |cos| between edge and capsule axis above which the contact is a line (two points)


def edge_contacts(cap, convex):
    """The capsule's contacts with its nearest edge of ``convex``, in world coordinates.

    cap: MJX GeomInfo (pos (3,), mat (3, 3), size (radius, half-length, _)); convex: MJX ConvexInfo
    (vert (V, 3), edge (E, 2) vertex ids, edge_face_normal (E, 2, 3), all in the convex's frame).
    Returns dist (2,) (negative = penetration, INACTIVE_DIST for an unused slot), pos (2, 3) and
    normal (2, 3) (from the capsule towards the convex), as MJX-JAX colliders do."""
    radius, half = cap.size[0], cap.size[1]
    centre = convex.mat.T @ (cap.pos - convex.pos)
    axis = convex.mat.T @ cap.mat[:, 2]
    a0, a1 = centre - axis * half, centre + axis * half
    edges = jnp.take(convex.vert, convex.edge, axis=0)  # (E, 2, 3)

    def nearest(edge):
        on_edge, on_axis = math.closest_segment_to_segment_points(edge[0], edge[1], a0, a1)
        return on_edge, on_axis, jnp.linalg.norm(on_edge - on_axis)

    on_edge, on_axis, gap = jax.vmap(nearest)(edges)
    i = jnp.argmin(gap)
    e0, e1 = edges[i, 0], edges[i, 1]
    on_edge, on_axis = on_edge[i], on_axis[i]
    # the axis lies on the outer side of both faces at this edge: the edge is the nearest feature
    outside = jnp.all(convex.edge_face_normal[i] @ (on_axis - on_edge) > 0)

    # line contact: the other end of the stretch of axis beside the edge (axis parameter in [-half, half])
    edge_dir = math.normalize(e1 - e0)
    parallel = jnp.abs(edge_dir @ axis) > PARALLEL_COS
    s0, s1 = (e0 - centre) @ axis, (e1 - centre) @ axis
    lo = jnp.clip(jnp.minimum(s0, s1), -half, half)
    hi = jnp.clip(jnp.maximum(s0, s1), -half, half)
    s_near = (on_axis - centre) @ axis
    s_far = jnp.where(jnp.abs(s_near - lo) > jnp.abs(s_near - hi), lo, hi)
    far_axis = centre + axis * s_far
    far_edge = math.closest_segment_point(e0, e1, far_axis)
    has_far = parallel & (jnp.abs(s_far - s_near) > 1e-4)

    axis_pts = jnp.stack([on_axis, far_axis])
    edge_pts = jnp.stack([on_edge, far_edge])
    normal, gaps = jax.vmap(math.normalize_with_norm)(edge_pts - axis_pts)
    used = outside & (gaps > 1e-6) & jnp.stack([jnp.array(True), has_far])
    dist = jnp.where(used, gaps - radius, INACTIVE_DIST)
    pos = (edge_pts + axis_pts + normal * radius) * 0.5  # midway between the edge and the capsule surface
    return dist, convex.pos + pos @ convex.mat.T, normal @ convex.mat.T


@collision_convex.collider(ncon=2)
def capsule_box_filled(cap, convex):
    """MJX-JAX's capsule-convex contacts, with the edge contact filled in where it finds none."""
    dist, pos, normal = collision_convex._capsule_convex(cap, convex)
    e_dist, e_pos, e_normal = edge_contacts(cap, convex)
    # MJX-JAX finds no overlap, yet the capsule axis passes within a radius of an edge: it overlaps
    fill = jnp.all(dist >= 0) & jnp.any(e_dist < 0)
    dist = jnp.where(fill, e_dist, dist)
    pos = jnp.where(fill, e_pos, pos)
    normal = jnp.where(fill, e_normal, normal)
    return dist, pos, jax.vmap(math.make_frame)(normal)
