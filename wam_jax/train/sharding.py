"""Device mesh, the ONE logical-axis rule table, and shardings for params, optimizer state and batches.

Parameters carry logical axis names (``nn.with_logical_partitioning``, names in TEAM.md); the table
:data:`LOGICAL_AXIS_RULES` maps them onto the mesh axes ``("data", "fsdp", "tensor")`` MaxText-style:
rules are tried in order and a logical axis takes the first rule whose mesh axis is still free in that
array, so e.g. an ``(embed, mlp)`` kernel becomes ``P("fsdp", "tensor")`` and a ``(lora, adaln)`` kernel
``P(None, "fsdp")``. A dimension that the assigned mesh axes do not divide is replicated instead (and
reported by :func:`sharding_report`), so odd-sized small tensors never break a mesh.

Batches are sharded on their leading axis over ``("data", "fsdp")`` (FSDP is data parallel for the
activations; ``tensor`` splits the model). Multi-host: :func:`initialize_distributed` (env-var driven:
``WAM_COORDINATOR_ADDRESS``/``WAM_NUM_PROCESSES``/``WAM_PROCESS_ID`` or SLURM) runs before anything touches
a device; each host loads ``global_batch / process_count`` samples and :func:`host_batch_to_global`
assembles the global ``jax.Array`` with ``jax.make_array_from_process_local_data``.
"""

from __future__ import annotations

import logging
import os
from collections.abc import Mapping
from typing import Any

import flax.linen as nn
import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from wam_jax.configs import MeshConfig

log = logging.getLogger(__name__)

MESH_AXES = ("data", "fsdp", "tensor")
BATCH_AXES = ("data", "fsdp")

# The one rule table (priority order matters: earlier rules claim their mesh axis first).
LOGICAL_AXIS_RULES: tuple[tuple[str, Any], ...] = (
    ("batch", BATCH_AXES),  # activations
    ("embed", "fsdp"),  # model width: FSDP-sharded (ZeRO-3 style all-gather per use)
    ("text_embed", "fsdp"),  # the 100352-wide text projection input
    ("motion_hidden", "fsdp"),
    ("mlp", "tensor"),
    ("heads", "tensor"),
    ("vocab", "tensor"),
    ("adaln", "fsdp"),  # (lora, adaln) modulation kernels: embed is absent, so adaln takes fsdp
    ("adaln", "tensor"),
    ("cross_embed", "fsdp"),
    ("mlp", "fsdp"),  # fallbacks for kernels without an embed axis (or when tensor = 1)
    ("heads", "fsdp"),
    ("vocab", "fsdp"),
    ("kv", None),
    ("lora", None),
    ("patch", None),
    ("embodiment", None),
    ("layers", None),
    ("conv_in", None),  # frozen VAE: small, replicated
    ("conv_out", None),
    ("norm", None),
)

# Arrays smaller than this stay replicated (an all-gather costs more than it saves); MeshConfig
# .min_shard_bytes overrides it per run.
MIN_SHARD_BYTES = 1 << 20


# ------------------------------------------------------------------------------ distributed init
def initialize_distributed(env: Mapping[str, str] | None = None) -> bool:
    """Call ``jax.distributed.initialize`` when the environment describes a multi-process job.

    Recognised (first match wins):
      * ``WAM_COORDINATOR_ADDRESS`` (host:port), ``WAM_NUM_PROCESSES``, ``WAM_PROCESS_ID`` and optional
        ``WAM_LOCAL_DEVICE_IDS`` (comma list): explicit, works with any launcher.
      * ``SLURM_NTASKS`` > 1 (srun): JAX's SLURM cluster detection fills in everything.
      * ``JAX_COORDINATOR_ADDRESS`` (+ ``JAX_NUM_PROCESSES``/``JAX_PROCESS_ID``): JAX's own variables.
    Returns True when a multi-process runtime was initialised. Must run before any device is touched.
    """
    env = os.environ if env is None else env
    if env.get("WAM_COORDINATOR_ADDRESS"):
        missing = [k for k in ("WAM_NUM_PROCESSES", "WAM_PROCESS_ID") if not env.get(k)]
        if missing:
            raise ValueError(
                f"WAM_COORDINATOR_ADDRESS is set but {missing} are not; set all three "
                "(WAM_COORDINATOR_ADDRESS=host:port WAM_NUM_PROCESSES=N WAM_PROCESS_ID=i)"
            )
        local = env.get("WAM_LOCAL_DEVICE_IDS")
        jax.distributed.initialize(
            coordinator_address=env["WAM_COORDINATOR_ADDRESS"],
            num_processes=int(env["WAM_NUM_PROCESSES"]),
            process_id=int(env["WAM_PROCESS_ID"]),
            local_device_ids=[int(x) for x in local.split(",")] if local else None,
        )
        return True
    if int(env.get("SLURM_NTASKS", "1")) > 1:
        jax.distributed.initialize()
        return True
    if env.get("JAX_COORDINATOR_ADDRESS"):
        jax.distributed.initialize()
        return True
    return False


# ------------------------------------------------------------------------------------------ mesh
def resolve_mesh_shape(mesh_cfg: MeshConfig, num_devices: int) -> tuple[int, int, int]:
    """(data, fsdp, tensor) with one -1 filled so that the product equals ``num_devices``."""
    shape = [mesh_cfg.data, mesh_cfg.fsdp, mesh_cfg.tensor]
    if shape.count(-1) > 1:
        raise ValueError(f"mesh config {mesh_cfg}: at most one axis may be -1")
    if any(s == 0 or s < -1 for s in shape):
        raise ValueError(f"mesh config {mesh_cfg}: axis sizes must be positive or -1")
    known = int(np.prod([s for s in shape if s != -1]))
    if -1 in shape:
        if num_devices % known:
            raise ValueError(
                f"mesh config {mesh_cfg}: {num_devices} devices are not divisible by the fixed axes "
                f"(product {known}); change --mesh.data/--mesh.fsdp/--mesh.tensor"
            )
        shape[shape.index(-1)] = num_devices // known
    if int(np.prod(shape)) != num_devices:
        raise ValueError(
            f"mesh config {mesh_cfg} -> {tuple(shape)} uses {int(np.prod(shape))} devices but "
            f"{num_devices} are present; set one axis to -1 or make the product match"
        )
    return tuple(shape)  # type: ignore[return-value]


def make_mesh(mesh_cfg: MeshConfig, devices: list | None = None) -> Mesh:
    """A ``Mesh`` over ``devices`` (default all) with axes :data:`MESH_AXES`.

    Devices are ordered by (process, local id) and reshaped row-major, so the trailing ``fsdp``/``tensor``
    axes stay inside a host (NVLink) and ``data`` spans hosts, as long as fsdp*tensor divides the local
    device count (checked).
    """
    devices = list(jax.devices() if devices is None else devices)
    devices.sort(key=lambda d: (d.process_index, d.id))
    shape = resolve_mesh_shape(mesh_cfg, len(devices))
    nproc = len({d.process_index for d in devices})
    if nproc > 1:
        local = len(devices) // nproc
        inner = shape[1] * shape[2]
        if local % inner and inner % local:
            raise ValueError(
                f"mesh {shape}: fsdp*tensor={inner} neither divides nor is a multiple of the {local} devices "
                "per host; pick fsdp*tensor = devices per host (or a divisor/multiple)"
            )
    return Mesh(np.array(devices, dtype=object).reshape(shape), MESH_AXES)


# ---------------------------------------------------------------------------------- shardings
def logical_to_spec(names: tuple | None, shape: tuple[int, ...], mesh: Mesh, *, dtype_bytes: int = 4,
                    rules=LOGICAL_AXIS_RULES, min_bytes: int = MIN_SHARD_BYTES) -> P:
    """Map one array's logical axis names to a PartitionSpec, replicating non-divisible/small dims."""
    if names is None or len(shape) == 0:
        return P()
    if int(np.prod(shape)) * dtype_bytes < min_bytes or len(shape) < 2:
        return P()
    # Drop rules onto size-1 mesh axes (e.g. tensor=1) so lower-priority rules can still shard the dim.
    live = tuple((n, ax) for n, ax in rules
                 if ax is None or int(np.prod([mesh.shape[a] for a in (ax if isinstance(ax, tuple) else (ax,))])) > 1)
    axes = nn.logical_to_mesh_axes(tuple(names), live)
    out = []
    for dim, ax in zip(shape, axes, strict=True):
        if ax is None:
            out.append(None)
            continue
        group = ax if isinstance(ax, tuple) else (ax,)
        size = int(np.prod([mesh.shape[a] for a in group]))
        out.append(ax if size > 1 and dim % size == 0 else None)
    return P(*out)


def _names_of(x) -> tuple | None:
    if isinstance(x, nn.LogicallyPartitioned):
        return tuple(x.names)
    if isinstance(x, nn.Partitioned):
        return tuple(x.names)
    return None


def logical_specs(boxed_tree) -> Any:
    """Tree of logical-name tuples (or None) from a tree of (abstract) boxed params."""
    return jax.tree.map(_names_of, boxed_tree, is_leaf=lambda x: isinstance(x, nn.Partitioned))


def param_shardings(abstract_boxed, mesh: Mesh, *, min_bytes: int = MIN_SHARD_BYTES) -> Any:
    """NamedShardings for an *unboxed* param tree, from the boxed abstract tree of ``jax.eval_shape(init)``."""

    def one(x):
        names = _names_of(x)
        v = x.value if isinstance(x, nn.Partitioned) else x
        return NamedSharding(mesh, logical_to_spec(names, tuple(v.shape), mesh, min_bytes=min_bytes,
                                                   dtype_bytes=np.dtype(v.dtype).itemsize))

    return jax.tree.map(one, abstract_boxed, is_leaf=lambda x: isinstance(x, nn.Partitioned))


def opt_state_shardings(abstract_opt_state, abstract_params, params_sharding, mesh: Mesh) -> Any:
    """Shardings for an optax state: leaves shaped like a parameter get that parameter's sharding
    (Adam moments, EMA), everything else (counts, scalars) is replicated.

    Matching is by tree path suffix: optax states embed the param tree, so a moment leaf's path ends with
    the param's path.
    """
    flat_p = {tuple(_key_str(k) for k in path): (leaf, s) for (path, leaf), s in zip(
        jax.tree_util.tree_flatten_with_path(abstract_params)[0], jax.tree.leaves(params_sharding), strict=True)}
    rep = NamedSharding(mesh, P())

    def one(path, leaf):
        keys = tuple(_key_str(k) for k in path)
        for n in range(len(keys), 0, -1):
            hit = flat_p.get(keys[-n:])
            if hit is not None and tuple(hit[0].shape) == tuple(leaf.shape):
                return hit[1]
        return rep

    return jax.tree_util.tree_map_with_path(one, abstract_opt_state)


def _key_str(k) -> str:
    for attr in ("key", "name", "idx"):
        if hasattr(k, attr):
            return str(getattr(k, attr))
    return str(k)


def batch_sharding(mesh: Mesh, ndim: int = 1) -> NamedSharding:
    """Leading (batch) axis over ``("data", "fsdp")``, the rest replicated."""
    return NamedSharding(mesh, P(BATCH_AXES, *([None] * (ndim - 1))))


def replicated(mesh: Mesh) -> NamedSharding:
    return NamedSharding(mesh, P())


def batch_shardings(mesh: Mesh, batch: Mapping[str, Any]) -> dict[str, NamedSharding]:
    return {k: batch_sharding(mesh, np.ndim(v) if not hasattr(v, "ndim") else v.ndim) for k, v in batch.items()}


def data_parallel_size(mesh: Mesh) -> int:
    return int(mesh.shape["data"] * mesh.shape["fsdp"])


def host_batch_to_global(batch: Mapping[str, np.ndarray], mesh: Mesh) -> dict[str, jax.Array]:
    """Assemble the global batch from this host's slice (leading axis = per-host samples)."""
    dp = data_parallel_size(mesh)
    out = {}
    for k, v in batch.items():
        v = np.asarray(v)
        global_b = v.shape[0] * jax.process_count()
        if global_b % dp:
            raise ValueError(
                f"batch key {k!r}: global batch {global_b} (= {v.shape[0]} per host x {jax.process_count()} "
                f"hosts) is not divisible by the data-parallel size {dp} (mesh data x fsdp)"
            )
        out[k] = jax.make_array_from_process_local_data(batch_sharding(mesh, v.ndim), v)
    return out


def sharding_report(abstract_boxed, shardings, *, min_bytes: int = MIN_SHARD_BYTES) -> list[str]:
    """Human-readable lines: params whose logical names asked for a mesh axis that did not divide."""
    lines = []
    flat_b = jax.tree_util.tree_flatten_with_path(
        abstract_boxed, is_leaf=lambda x: isinstance(x, nn.Partitioned))[0]
    for (path, x), s in zip(flat_b, jax.tree.leaves(shardings), strict=True):
        names = _names_of(x)
        v = x.value if isinstance(x, nn.Partitioned) else x
        if names and len(v.shape) >= 2 and all(a is None for a in s.spec) and \
                int(np.prod(v.shape)) * 4 >= min_bytes:
            lines.append(f"replicated {jax.tree_util.keystr(path)} shape={tuple(v.shape)} names={names}")
    return lines
