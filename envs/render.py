"""Batched egocentric RGB (+ depth) rendering: a pure-JAX ray caster over primitive geoms.

Runs on CPU and GPU (jit + vmap over envs). Every pixel's ray (pinhole model of the head camera,
vertical ``fovy`` from the model) is intersected analytically with every visible primitive geom —
plane, sphere, capsule, box (cylinders are drawn as capsules) — in the geom's local frame; the nearest
hit gives the depth and a Lambert-shaded ``geom_rgba`` colour (plus a checker pattern on planes so
motion is visible on the floor). Meshes (the 393k-triangle G1 visual meshes) are never traced: the
robot is seen through its primitive proxies and colliders (envs/g1.py), as the reference notes advise.

MuJoCo Warp's batch ray tracer (``mjx.create_render_context`` / ``mjx.render``) is the other renderer,
for envs with MJX-Warp physics: envs/render_warp.py (same camera and geoms, same depth, Warp's shading;
``--run.renderer warp`` in the evaluator, ``--renderers warp`` in the benchmark). :func:`warp_status`
says whether it is available here; this JAX caster is the default everywhere.

Shapes: ``render(data) -> (rgb uint8 (H, W, 3), depth f32 (H, W))`` per env; ``jax.vmap`` for batches.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

SKY = np.array([0.62, 0.75, 0.9], np.float32)
LIGHT = np.array([0.35, 0.25, 0.9], np.float32) / np.linalg.norm([0.35, 0.25, 0.9])
FAR = 20.0


def warp_status() -> str:
    """'available' or the reason the MJX-Warp renderer cannot be used in this environment."""
    try:
        import warp  # noqa: F401
    except Exception as e:  # noqa: BLE001 - any import failure means unavailable
        return f"unavailable (warp-lang not importable: {type(e).__name__}: {e}); using the JAX ray caster"
    try:
        from mujoco import mjx

        if not hasattr(mjx, "create_render_context"):
            return "unavailable (this mujoco-mjx has no create_render_context); using the JAX ray caster"
    except Exception as e:  # noqa: BLE001
        return f"unavailable (mujoco.mjx import failed: {e}); using the JAX ray caster"
    return "available (envs/render_warp.py, for warp physics; the JAX ray caster is the default)"


@dataclasses.dataclass(frozen=True)
class Renderer:
    """Ray caster for one camera of one compiled model. Build once; ``render`` is pure JAX."""

    width: int
    height: int
    camera: int
    fovy: float
    planes: np.ndarray
    spheres: np.ndarray
    capsules: np.ndarray
    boxes: np.ndarray
    rgba: np.ndarray  # (ngeom, 4)
    size: np.ndarray  # (ngeom, 3)
    skipped: tuple[str, ...]

    @staticmethod
    def create(model, width: int = 64, height: int = 64, camera: str | int = "head_cam",
               geom_groups=(0, 1, 3, 4), exclude_geoms=("head_proxy",)) -> Renderer:
        import mujoco

        if width <= 0 or height <= 0:
            raise ValueError(f"render size must be positive, got {width}x{height}")
        cam = camera if isinstance(camera, int) else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0 or cam >= model.ncam:
            raise KeyError(f"camera {camera!r} not in the model (cameras: "
                           f"{[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]})")
        G = mujoco.mjtGeom
        kinds = {"plane": [], "sphere": [], "capsule": [], "box": []}
        skipped = []
        for g in range(model.ngeom):
            name = mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_GEOM, g) or f"geom{g}"
            if model.geom_rgba[g, 3] <= 0 or int(model.geom_group[g]) not in geom_groups or name in exclude_geoms:
                continue
            t = int(model.geom_type[g])
            if t == int(G.mjGEOM_PLANE):
                kinds["plane"].append(g)
            elif t == int(G.mjGEOM_SPHERE):
                kinds["sphere"].append(g)
            elif t in (int(G.mjGEOM_CAPSULE), int(G.mjGEOM_CYLINDER)):
                kinds["capsule"].append(g)
            elif t == int(G.mjGEOM_BOX):
                kinds["box"].append(g)
            else:
                skipped.append(name)
        arr = {k: np.asarray(v, np.int32) for k, v in kinds.items()}
        return Renderer(width=width, height=height, camera=int(cam), fovy=float(model.cam_fovy[cam]),
                        planes=arr["plane"], spheres=arr["sphere"], capsules=arr["capsule"], boxes=arr["box"],
                        rgba=np.asarray(model.geom_rgba, np.float32), size=np.asarray(model.geom_size, np.float32),
                        skipped=tuple(skipped))

    # --------------------------------------------------------------------------------- rays
    def camera_rays(self):
        """Unit ray directions in the camera frame (H*W, 3): x right, y up, looking down -z."""
        t = math.tan(math.radians(self.fovy) / 2)
        aspect = self.width / self.height
        xs = (np.arange(self.width) + 0.5) / self.width * 2 - 1
        ys = 1 - (np.arange(self.height) + 0.5) / self.height * 2
        x, y = np.meshgrid(xs * t * aspect, ys * t)
        d = np.stack([x, y, -np.ones_like(x)], -1).reshape(-1, 3)
        return (d / np.linalg.norm(d, axis=-1, keepdims=True)).astype(np.float32)

    def render(self, data):
        """One env: data has cam_xpos, cam_xmat, geom_xpos, geom_xmat. -> (rgb uint8 (H,W,3), depth (H,W))."""
        o = data.cam_xpos[self.camera]
        R = data.cam_xmat[self.camera].reshape(3, 3)
        dirs = jnp.asarray(self.camera_rays()) @ R.T  # (N, 3) world
        gpos = data.geom_xpos
        gmat = data.geom_xmat.reshape(-1, 3, 3)
        best_t = jnp.full(dirs.shape[0], FAR)
        best_n = jnp.zeros_like(dirs)
        best_c = jnp.broadcast_to(jnp.asarray(SKY), dirs.shape)

        for ids, fn in ((self.planes, _hit_plane), (self.spheres, _hit_sphere), (self.capsules, _hit_capsule),
                        (self.boxes, _hit_box)):
            if len(ids) == 0:
                continue
            Rg = gmat[ids]  # (G, 3, 3)
            ol = jnp.einsum("gji,gj->gi", Rg, o[None] - gpos[ids])  # (G, 3) origin in geom frame
            dl = jnp.einsum("gji,nj->gni", Rg, dirs)  # (G, N, 3)
            t, nl = fn(ol[:, None, :], dl, jnp.asarray(self.size[ids])[:, None, :])  # (G, N), (G, N, 3)
            nw = jnp.einsum("gij,gnj->gni", Rg, nl)
            col = jnp.broadcast_to(jnp.asarray(self.rgba[ids, :3])[:, None, :], nw.shape)
            if fn is _hit_plane:  # checker pattern on the floor (2 x 2 tiles of 0.5 m)
                hit = o[None, None] + t[..., None] * dirs[None]
                chk = (jnp.floor(hit[..., 0] * 2) + jnp.floor(hit[..., 1] * 2)) % 2
                col = col * (0.85 + 0.15 * chk[..., None])
            i = jnp.argmin(t, axis=0)
            tg = jnp.take_along_axis(t, i[None], 0)[0]
            ng = jnp.take_along_axis(nw, i[None, :, None], 0)[0]
            cg = jnp.take_along_axis(col, i[None, :, None], 0)[0]
            closer = tg < best_t
            best_t = jnp.where(closer, tg, best_t)
            best_n = jnp.where(closer[:, None], ng, best_n)
            best_c = jnp.where(closer[:, None], cg, best_c)
        hit = best_t < FAR
        n = best_n * jnp.where(jnp.sum(best_n * dirs, -1, keepdims=True) > 0, -1.0, 1.0)  # face the camera
        shade = 0.35 + 0.65 * jnp.clip(n @ jnp.asarray(LIGHT), 0.0, 1.0)
        rgb = jnp.where(hit[:, None], best_c * shade[:, None], jnp.asarray(SKY))
        rgb = (jnp.clip(rgb, 0, 1) * 255 + 0.5).astype(jnp.uint8).reshape(self.height, self.width, 3)
        depth = jnp.where(hit, best_t, FAR).reshape(self.height, self.width)
        return rgb, depth

    def render_batch(self, data, batch: int = 512):
        """Batched data (leading env axis) -> (B, H, W, 3) uint8, (B, H, W) depth.

        Renders ``batch`` envs at a time (``lax.map`` over groups): the per-ray x per-geom intermediates
        of all envs at once would not fit in GPU memory at thousands of envs."""
        view = View(data.cam_xpos, data.cam_xmat, data.geom_xpos, data.geom_xmat)
        n = view.cam_xpos.shape[0]
        b = min(batch, n)
        while n % b:
            b -= 1
        grouped = jax.tree_util.tree_map(lambda x: x.reshape((n // b, b) + x.shape[1:]), view)
        rgb, depth = jax.lax.map(jax.vmap(self.render), grouped)
        return rgb.reshape((n,) + rgb.shape[2:]), depth.reshape((n,) + depth.shape[2:])


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class View:
    """The arrays the renderer reads (from mjx.Data, mujoco.MjData or a stacked batch of them)."""

    cam_xpos: jax.Array
    cam_xmat: jax.Array
    geom_xpos: jax.Array
    geom_xmat: jax.Array


# ------------------------------------------------------------------------ ray / primitive hits
# All in the geom's local frame; o (G, 1, 3), d (G, N, 3), s (G, 1, 3) sizes. Return (t (G, N), n (G, N, 3)).
def _hit_plane(o, d, s):
    del s
    t = -o[..., 2] / jnp.where(jnp.abs(d[..., 2]) < 1e-9, -1e-9, d[..., 2])
    ok = (t > 1e-4) & (o[..., 2] > 0)
    n = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), d.shape)
    return jnp.where(ok, t, FAR), n


def _sphere_t(o, d, r):
    b = jnp.sum(o * d, -1)
    c = jnp.sum(o * o, -1) - r**2
    disc = b * b - c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    t0, t1 = -b - sq, -b + sq
    t = jnp.where(t0 > 1e-4, t0, t1)
    return jnp.where((disc >= 0) & (t > 1e-4), t, FAR)


def _hit_sphere(o, d, s):
    t = _sphere_t(o, d, s[..., 0])
    p = o + t[..., None] * d
    return t, p / jnp.maximum(jnp.linalg.norm(p, axis=-1, keepdims=True), 1e-9)


def _hit_capsule(o, d, s):
    r, h = s[..., 0], s[..., 1]
    # infinite cylinder along z, clipped to |z| <= h
    a = d[..., 0] ** 2 + d[..., 1] ** 2
    b = o[..., 0] * d[..., 0] + o[..., 1] * d[..., 1]
    c = o[..., 0] ** 2 + o[..., 1] ** 2 - r**2
    disc = b * b - a * c
    sq = jnp.sqrt(jnp.maximum(disc, 0.0))
    a_safe = jnp.maximum(a, 1e-12)
    tc = (-b - sq) / a_safe
    tc = jnp.where(tc > 1e-4, tc, (-b + sq) / a_safe)
    zc = o[..., 2] + tc * d[..., 2]
    tc = jnp.where((disc >= 0) & (a > 1e-12) & (jnp.abs(zc) <= h) & (tc > 1e-4), tc, FAR)
    off = jnp.stack([jnp.zeros_like(h), jnp.zeros_like(h), h], -1)
    t1 = _sphere_t(o - off, d, r)
    t2 = _sphere_t(o + off, d, r)
    t = jnp.minimum(tc, jnp.minimum(t1, t2))
    p = o + t[..., None] * d
    axis = jnp.clip(p[..., 2], -h, h)
    n = p - jnp.stack([jnp.zeros_like(axis), jnp.zeros_like(axis), axis], -1)
    return t, n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-9)


def _hit_box(o, d, s):
    inv = 1.0 / jnp.where(jnp.abs(d) < 1e-9, 1e-9, d)
    t1 = (-s - o) * inv
    t2 = (s - o) * inv
    tmin = jnp.minimum(t1, t2)
    tmax = jnp.maximum(t1, t2)
    tn = jnp.max(tmin, -1)
    tf = jnp.min(tmax, -1)
    t = jnp.where(tn > 1e-4, tn, tf)
    ok = (tf >= tn) & (t > 1e-4)
    axis = jnp.argmax(tmin, -1)
    sign = -jnp.sign(jnp.take_along_axis(d, axis[..., None], -1))
    n = jax.nn.one_hot(axis, 3) * sign
    return jnp.where(ok, t, FAR), n
