"""Primitive-geom props shared by the task scenes (tables, bins, cabinets, carts, shelves, boards).

Everything is built with `mujoco.MjSpec` from boxes, spheres and capsules only, so the scenes stay
inside MJX-JAX's collision table (no cylinders, no meshes). Each builder adds bodies under the world
body and returns the names it created, so tasks can look the ids up after `spec.compile()`.

Conventions: positions in metres, world frame, z up; the robot starts near the origin facing +x.
Box sizes are MuJoCo half-extents.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.g1 import WORLD_CONAFFINITY, WORLD_CONTYPE

WOOD = (0.55, 0.38, 0.22, 1.0)
WHITE = (0.92, 0.92, 0.92, 1.0)
GREY = (0.5, 0.5, 0.55, 1.0)
DARK = (0.2, 0.2, 0.22, 1.0)

BOX = mujoco.mjtGeom.mjGEOM_BOX
SPHERE = mujoco.mjtGeom.mjGEOM_SPHERE
CAPSULE = mujoco.mjtGeom.mjGEOM_CAPSULE
SLIDE = mujoco.mjtJoint.mjJNT_SLIDE
HINGE = mujoco.mjtJoint.mjJNT_HINGE

# Props use the world's contact bits from envs/g1.py (collide with the robot's primitive colliders and
# with each other, no explicit pairs needed); geoms that only decorate use 0/0.
PROP_CONTYPE = WORLD_CONTYPE
PROP_CONAFFINITY = WORLD_CONAFFINITY


def box(body, name: str, half, pos=(0, 0, 0), rgba=GREY, *, collide: bool = True,
        friction=(1.0, 0.02, 0.001), mass: float | None = None, quat=None):
    """Add a box geom (half-extents `half`) to `body`; returns the geom spec."""
    g = body.add_geom(name=name, type=BOX, size=list(half) + [0.0] * (3 - len(half)), pos=list(pos),
                      rgba=list(rgba), friction=list(friction))
    if quat is not None:
        g.quat = list(quat)
    g.contype = PROP_CONTYPE if collide else 0
    g.conaffinity = PROP_CONAFFINITY if collide else 0
    if mass is not None:
        g.mass = mass
    return g


def table(spec: mujoco.MjSpec, name: str, pos, half_xy=(0.3, 0.4), height=0.72, rgba=WOOD,
          leg_inset=0.03, top_thickness=0.03, mocap=True):
    """A static table (a mocap body, so resets can move it): top surface at z = `height`, body origin on
    the floor below the top's centre. Legs are thin boxes at the corners; the space under the top is free."""
    b = spec.worldbody.add_body(name=name, pos=[pos[0], pos[1], 0.0], mocap=mocap)
    box(b, f"{name}_top", (half_xy[0], half_xy[1], top_thickness / 2),
        (0, 0, height - top_thickness / 2), rgba)
    lx, ly = half_xy[0] - leg_inset, half_xy[1] - leg_inset
    leg_h = (height - top_thickness) / 2
    for i, (sx, sy) in enumerate(((1, 1), (1, -1), (-1, 1), (-1, -1))):
        box(b, f"{name}_leg{i}", (0.02, 0.02, leg_h), (sx * lx, sy * ly, leg_h), rgba)
    return b


def open_bin(parent, name: str, half, wall=0.01, rgba=GREY, pos=(0, 0, 0), *, mass=None):
    """An open-top container: a floor plate and four walls, inner half-extents `half` (x, y, z),
    bottom at the body's origin. Returns the geoms' parent body (no new body is created)."""
    hx, hy, hz = half
    px, py, pz = pos
    kw = {} if mass is None else {"mass": mass / 5}
    box(parent, f"{name}_floor", (hx + wall, hy + wall, wall / 2), (px, py, pz + wall / 2), rgba, **kw)
    box(parent, f"{name}_wxp", (wall / 2, hy + wall, hz), (px + hx + wall / 2, py, pz + hz), rgba, **kw)
    box(parent, f"{name}_wxn", (wall / 2, hy + wall, hz), (px - hx - wall / 2, py, pz + hz), rgba, **kw)
    box(parent, f"{name}_wyp", (hx, wall / 2, hz), (px, py + hy + wall / 2, pz + hz), rgba, **kw)
    box(parent, f"{name}_wyn", (hx, wall / 2, hz), (px, py - hy - wall / 2, pz + hz), rgba, **kw)
    return parent


def free_object(spec: mujoco.MjSpec, name: str, geom_type, size, pos, rgba, mass: float,
                friction=(1.2, 0.02, 0.001)):
    """A graspable free-floating object with one collidable geom `name` (body `name`, joint
    `name`_free). Capsules are used for bottle-like objects (MJX-JAX has no cylinder-box contact)."""
    b = spec.worldbody.add_body(name=name, pos=list(pos))
    b.add_freejoint(name=f"{name}_free")
    g = b.add_geom(name=name, type=geom_type, size=list(size) + [0.0] * (3 - len(size)), rgba=list(rgba),
                   friction=list(friction), mass=mass)
    g.contype, g.conaffinity = PROP_CONTYPE, PROP_CONAFFINITY
    g.condim = 4  # torsional friction keeps a pinched object from spinning out of the jaws
    return b


def slide_body(spec_parent, name: str, pos, axis, rng_lim, *, damping=2.0, frictionloss=0.0, armature=0.0,
               mass: float | None = None):
    """A child body on one slide joint `name`_slide along `axis` limited to `rng_lim`. `mass` gives the
    body an explicit point-like inertia (needed when it carries no geoms)."""
    b = spec_parent.add_body(name=name, pos=list(pos))
    if mass is not None:
        b.mass = mass
        b.inertia = [1e-3 * mass] * 3
        b.explicitinertial = True
    b.add_joint(name=f"{name}_slide", type=SLIDE, axis=list(axis), range=list(rng_lim), damping=damping,
                frictionloss=frictionloss, armature=armature)
    return b


def quat_z(yaw: float):
    """wxyz quaternion of a rotation by `yaw` about +z."""
    return [float(np.cos(yaw / 2)), 0.0, 0.0, float(np.sin(yaw / 2))]


# ----------------------------------------------------------------------------- pure-JAX reset helpers
def uniform(key, lo_hi):
    """A scalar U(lo, hi) draw (jax)."""
    import jax

    return jax.random.uniform(key, (), minval=lo_hi[0], maxval=lo_hi[1])


def yaw_quat(yaw):
    """wxyz quaternion (jnp) of a yaw angle (jnp scalar)."""
    import jax.numpy as jnp

    return jnp.stack([jnp.cos(yaw / 2), jnp.zeros_like(yaw), jnp.zeros_like(yaw), jnp.sin(yaw / 2)])


def place_mocap(mocap_pos, mocap_quat, mid: int, x, y, z=0.0, yaw=None):
    """Set mocap body `mid` to (x, y, z) and, if given, a yaw; returns the updated arrays."""
    import jax.numpy as jnp

    mocap_pos = mocap_pos.at[mid].set(jnp.stack([jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32),
                                                 jnp.asarray(z, jnp.float32)]))
    if yaw is not None:
        mocap_quat = mocap_quat.at[mid].set(yaw_quat(jnp.asarray(yaw, jnp.float32)))
    return mocap_pos, mocap_quat


def place_free(qpos, adr: int, x, y, z, yaw=0.0):
    """Set the 7 qpos values of a free joint at address `adr` (position + yaw-only orientation)."""
    import jax.numpy as jnp

    q = jnp.concatenate([jnp.stack([jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32),
                                    jnp.asarray(z, jnp.float32)]), yaw_quat(jnp.asarray(yaw, jnp.float32))])
    return qpos.at[adr:adr + 7].set(q.astype(qpos.dtype))


def local_xy(p, origin, yaw):
    """World point(s) `p` (..., 3) expressed in a frame at `origin` (3,) rotated by `yaw` about z."""
    import jax.numpy as jnp

    d = jnp.asarray(p) - jnp.asarray(origin)
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.stack([c * d[..., 0] + s * d[..., 1], -s * d[..., 0] + c * d[..., 1], d[..., 2]], axis=-1)


def inside(p_local, half, z_range):
    """Bool: |x| < half[0], |y| < half[1] and z_range[0] < z < z_range[1] (local coordinates)."""
    import jax.numpy as jnp

    return ((jnp.abs(p_local[..., 0]) < half[0]) & (jnp.abs(p_local[..., 1]) < half[1])
            & (p_local[..., 2] > z_range[0]) & (p_local[..., 2] < z_range[1]))


def robot_sites(sim, data) -> dict:
    """World positions of both grasp sites (for the experts' closed-loop reaching)."""
    import jax.numpy as jnp

    s = jnp.asarray(data.site_xpos)
    return {"grasp_left": s[int(sim.robot.grasp_sites[0])], "grasp_right": s[int(sim.robot.grasp_sites[1])]}
