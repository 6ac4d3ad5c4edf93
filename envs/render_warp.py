"""Batched egocentric RGB + depth through MuJoCo Warp's ray tracer (``mjx.refit_bvh`` + ``mjx.render``).

The MJX-Warp counterpart of the JAX ray caster in envs/render.py, for envs built with ``physics="warp"``:
the same camera, geom groups and exclusions, one BVH refit and one render kernel for the whole batch.
Warp allocates its image buffers for exactly ``n_envs`` worlds when the renderer is created, so one
WarpRenderer serves one batch size (``render_batch`` says so otherwise). The pictures are the same scene
from the same camera, but the shading differs from the JAX caster's (Warp's lighting, no floor checker):
train and evaluate a policy with one renderer.

Shapes: ``render_batch(data) -> (rgb uint8 (B, H, W, 3), depth f32 (B, H, W))``, depth in metres along the
pixel's ray, ``FAR`` where nothing is hit, as the JAX caster (Warp's own depth is along the optical axis).
"""

from __future__ import annotations

import copy
import dataclasses
from typing import Any

import jax
import jax.numpy as jnp

from envs.render import FAR, Renderer

HIDDEN_GROUP = 5  # geoms the renderer must not see are moved to this group, which is never enabled


@dataclasses.dataclass(frozen=True)
class WarpRenderer:
    """Renderer of one camera for a batch of ``n_envs`` warp envs. Build once; ``render_batch`` is traceable.

    Keep the WarpRenderer referenced while a compiled program that calls it runs: its context owns the
    Warp buffers the program's render call looks up (they are freed with it)."""

    mx: Any  # the env's mjx.Model (impl warp)
    context: Any  # mjx RenderContext: owns Warp's BVH and image buffers
    n_envs: int
    width: int
    height: int
    camera: int
    inv_cos: Any  # (H, W) 1 / cos(angle of the pixel's ray to the optical axis): Warp's z-depth -> ray length

    @staticmethod
    def create(env, n_envs: int, width: int = 64, height: int = 64, camera: str | int = "head_cam",
               geom_groups=(0, 1, 3, 4), exclude_geoms=("head_proxy",)) -> WarpRenderer:
        """``env``: an :class:`envs.env.Env` with ``physics="warp"``; geoms outside ``geom_groups``, named in
        ``exclude_geoms`` or fully transparent are not drawn (the JAX caster's defaults)."""
        import mujoco
        from mujoco import mjx

        if env.physics != "warp":
            raise ValueError(f"WarpRenderer renders envs with physics='warp'; this env has physics={env.physics!r} "
                             "(use envs.render.Renderer)")
        if width <= 0 or height <= 0 or n_envs <= 0:
            raise ValueError(f"render size and n_envs must be positive, got {width}x{height}, n_envs={n_envs}")
        model = env.sim.model
        cam = camera if isinstance(camera, int) else mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        if cam < 0 or cam >= model.ncam:
            raise KeyError(f"camera {camera!r} not in the model (cameras: "
                           f"{[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_CAMERA, i) for i in range(model.ncam)]})")
        if HIDDEN_GROUP in geom_groups:
            raise ValueError(f"geom group {HIDDEN_GROUP} is reserved for hidden geoms")
        seen = copy.deepcopy(model)  # only the context's geom selection reads it; physics keeps env.mx
        for g in range(seen.ngeom):
            name = mujoco.mj_id2name(seen, mujoco.mjtObj.mjOBJ_GEOM, g)
            if seen.geom_rgba[g, 3] <= 0 or int(seen.geom_group[g]) not in geom_groups or name in exclude_geoms:
                seen.geom_group[g] = HIDDEN_GROUP
        ctx = mjx.create_render_context(mjm=seen, nworld=n_envs, cam_res=(width, height), render_rgb=True,
                                        render_depth=True, use_textures=False, use_shadows=False,
                                        enabled_geom_groups=list(geom_groups), cam_active=[int(cam)])
        rays = Renderer.create(model, width, height, int(cam)).camera_rays()  # the JAX caster's pixel rays
        inv_cos = (1.0 / abs(rays[:, 2])).reshape(height, width)
        return WarpRenderer(mx=env.mx, context=ctx, n_envs=n_envs, width=width, height=height, camera=int(cam),
                            inv_cos=inv_cos)

    def render_batch(self, data):
        """Batched warp mjx.Data (leading env axis of ``n_envs``) -> (B, H, W, 3) uint8, (B, H, W) depth."""
        from mujoco import mjx

        n = data.qpos.shape[0]
        if n != self.n_envs:
            raise ValueError(f"this WarpRenderer was created for {self.n_envs} envs (Warp's image buffers are "
                             f"sized then); got a batch of {n}")
        rc = self.context.pytree()
        data = jax.vmap(mjx.refit_bvh, in_axes=(None, 0, None))(self.mx, data, rc)
        packed_rgb, raw_depth, _ = jax.vmap(mjx.render, in_axes=(None, 0, None))(self.mx, data, rc)
        rgb = jax.vmap(lambda x: mjx.get_rgb(rc, self.camera, x))(packed_rgb)  # float in [0, 1]
        z = jax.vmap(lambda x: mjx.get_depth(rc, self.camera, x, FAR))(raw_depth)[..., 0] * FAR  # along the axis
        depth = jnp.minimum(z * jnp.asarray(self.inv_cos, jnp.float32), FAR)
        rgb = jnp.round(jnp.clip(rgb, 0.0, 1.0) * 255.0).astype(jnp.uint8)
        return rgb, jnp.where(z > 0, depth, FAR)


RENDERERS = ("jax", "warp")


def create_renderer(kind: str, env, n_envs: int, width: int, height: int):
    """The egocentric renderer named ``kind`` for ``n_envs`` envs of ``env``: "jax" (envs.render.Renderer,
    any physics, any batch) or "warp" (:class:`WarpRenderer`, warp physics, exactly ``n_envs``)."""
    if kind == "warp":
        return WarpRenderer.create(env, n_envs, width, height)
    if kind == "jax":
        return Renderer.create(env.sim.model, width, height)
    raise ValueError(f"renderer must be one of {RENDERERS}, got {kind!r}")
