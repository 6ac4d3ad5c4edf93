"""The training loop: ``run_stage(cfg, stage) -> checkpoint_dir`` and the ``experiments/stageN.py`` entry.

One loop for every stage and scale (1 CPU to 16 hosts x 8 GPUs):

  1. ``jax.distributed.initialize`` when the environment describes a multi-process job (sharding.py);
  2. mesh from ``cfg.mesh``; the prompt table from the datasets' prompts; this host's data iterator;
  3. :class:`Trainer`: abstract init (``jax.eval_shape``) -> logical-axis shardings -> jitted sharded init
     (weights are created directly sharded) -> jitted step with in/out shardings and donated state;
  4. resume from the latest complete checkpoint in ``train.workdir`` if there is one (params, optimizer,
     step, RNG and the data-iterator state, so the data order continues exactly); otherwise
     ``train.init_from`` (a previous stage's checkpoint dir) supplies the params; otherwise fresh init;
  5. steps with a progress bar, dispatched one ahead of the host (the host's per-step work overlaps the
     device; log, checkpoint and last steps are waited for); metrics (loss, grad norm, lr, samples/s,
     tokens/s, MFU) to stdout, TensorBoard and JSONL every ``train.log_every`` steps; async checkpoint
     every ``train.ckpt_every``;
  6. a non-finite loss/gradient stops the run with the step and batch index (:class:`NonFiniteError`);
     the step left the state unchanged and nothing after the last good checkpoint is written.
"""

from __future__ import annotations

import logging
import math
import os
import time
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from wam_jax import configs
from wam_jax.train import checkpoint as ckpt_lib
from wam_jax.train import metrics as metrics_lib
from wam_jax.train import optim, sharding
from wam_jax.train import state as state_lib
from wam_jax.train import step as step_lib

log = logging.getLogger(__name__)


PARAMS_ON = ("device", "host")  # Trainer.init(params_on=): where the fresh params are drawn


class NonFiniteError(RuntimeError):
    """Raised when a step's loss or gradient norm is NaN/inf; carries ``step`` and ``batch_index``."""

    def __init__(self, step: int, batch_index: int, metrics: Mapping[str, float]):
        self.step, self.batch_index, self.metrics = step, batch_index, dict(metrics)
        super().__init__(
            f"non-finite loss/gradient at step {step} (data batch index {batch_index}): "
            + ", ".join(f"{k}={v:.4g}" for k, v in metrics.items())
            + ". The state was left unchanged and no checkpoint was written after the last good one; "
            "inspect that batch (e.g. NaN/inf in state/actions or extreme norm stats), or lower the "
            "learning rate, then resume from the last checkpoint."
        )


# ------------------------------------------------------------------------------------- the model
def build_model(cfg: configs.Config):
    """``MotionWAM(cfg.model)`` with the train config's remat policy where the model takes one."""
    from wam_jax.models.wam import MotionWAM

    fields = {f.name for f in MotionWAM.__dataclass_fields__.values()} if hasattr(MotionWAM, "__dataclass_fields__") \
        else set()
    if "remat" in fields:
        return MotionWAM(cfg.model, remat=cfg.train.remat)
    return MotionWAM(cfg.model)


def example_batch(cfg: configs.Config, batch_size: int, stage: int) -> dict[str, np.ndarray]:
    """A random batch with the data pipeline's shapes (init, plans, benchmarks)."""
    from wam_jax.models.wam import dummy_batch

    return dummy_batch(cfg.model, batch_size, stage=stage)


def model_batch_keys(stage: int) -> tuple[str, ...]:
    base = ("frames", "prompt_id")
    return base if stage == 1 else base + ("state", "state_mask", "actions", "action_mask", "embodiment_id")


def select_batch(batch: Mapping[str, Any], stage: int, *, where: str = "batch") -> dict[str, np.ndarray]:
    """The keys the stage's step consumes (others, e.g. episode indices, stay on the host)."""
    keys = model_batch_keys(stage)
    missing = [k for k in keys if k not in batch]
    if missing:
        raise KeyError(f"{where} for stage {stage} is missing {missing}; has {sorted(batch)} "
                       "(the stage-2/3 loader must add state/actions/masks/embodiment_id)")
    return {k: np.asarray(batch[k]) for k in keys}


# ------------------------------------------------------------------------------------- the trainer
class Trainer:
    """Everything compiled for one (config, stage, mesh): shardings, init, step.

    Attributes: ``model``, ``tx``, ``schedules``, ``abstract_state`` (ShapeDtypeStructs with shardings),
    ``state_shardings``, ``param_logical`` (boxed abstract params), ``table_spec``.
    """

    def __init__(self, cfg: configs.Config, stage: int, mesh, table_spec: jax.ShapeDtypeStruct,
                 model=None):
        self.cfg, self.stage, self.mesh = cfg, stage, mesh
        self.model = build_model(cfg) if model is None else model
        self.table_spec = table_spec
        ex = example_batch(cfg, 1, 2)  # host numpy

        def init_variables(rng):
            # the prompt rows made inside the trace: a jax array made out here would live on the default
            # device (a GPU), which the host draw of ``init(params_on="host")`` must not touch
            ex_rows = jnp.zeros((1, *table_spec.shape[1:]), table_spec.dtype)
            return self.model.init_all(rng, ex, ex_rows)

        stage_cfg = cfg.train.stage(stage)
        # the optimizer only needs the group names; one abstract trace then gives boxed params + state
        from wam_jax.models.wam import PARAM_KEYS

        self.tx, self.schedules = optim.make_optimizer(cfg.train, stage_cfg, stage, dict.fromkeys(PARAM_KEYS))
        ema_groups = optim.trainable_groups(stage) if cfg.train.ema_decay > 0 else ()

        self._init_params = lambda param_rng: nn.unbox(init_variables(param_rng)["params"])
        self._state_from_params = lambda params, rng: state_lib.create(params, self.tx, rng, ema_groups=ema_groups)

        def init_both(rng):
            boxed = init_variables(rng)["params"]
            return boxed, self._state_from_params(nn.unbox(boxed), rng)

        boxed, abstract = jax.eval_shape(init_both, jax.random.PRNGKey(0))
        self.param_logical = boxed
        p_sh = sharding.param_shardings(boxed, mesh, min_bytes=cfg.mesh.min_shard_bytes)
        rep = sharding.replicated(mesh)
        self.state_shardings = state_lib.TrainState(
            step=rep, params=p_sh,
            opt_state=sharding.opt_state_shardings(abstract.opt_state, abstract.params, p_sh, mesh),
            ema={k: p_sh[k] for k in abstract.ema}, rng=rep,
        )
        self.abstract_state = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s),
                                           abstract, self.state_shardings)
        self.step_fn = step_lib.make_train_step(self.model, cfg, stage, self.tx, self.schedules, mesh=mesh)
        self._jit_step = None
        self._batch_spec = None

    def init(self, rng, param_prng_impl: str | None = None, params_on: str = "device") -> state_lib.TrainState:
        """Fresh state, created directly with its shardings.

        ``param_prng_impl``: None draws the params from ``rng`` itself (threefry: the same numbers on every
        mesh). A jax PRNG implementation name (e.g. ``"unsafe_rbg"``) draws them from a key of that
        implementation seeded from ``rng`` instead: other numbers (which may also depend on the mesh),
        and on a CPU the init compiles ~3x faster (82 -> 25 s at full size). ``state.rng`` is the same
        threefry key either way.

        ``params_on``: "device" (the default) draws the params on the state's devices. "host" draws
        them with the host's CPU backend and copies them onto the state's shardings; the optimizer
        state and EMA are then built on the devices. The same initializers; threefry bits do not depend
        on the backend, so the numbers match "device" up to the backends' float rounding. It exists for
        the single-GPU benchmarks: at full size the device init took 154-247 s of an H200 (sessions
        19-21, not profiled), where a 2-core CPU draws the 10.7 GB of params in ~70 s (compile
        included). Single-process only (every process would copy the whole model).
        """
        if params_on not in PARAMS_ON:
            raise ValueError(f"Trainer.init(params_on={params_on!r}): must be one of {PARAMS_ON}")

        def draw(rng):  # the params, from rng itself or from a key of param_prng_impl seeded from it
            if param_prng_impl is None:
                return self._init_params(rng)
            seed = jax.random.bits(jax.random.fold_in(rng, 1), (), jnp.uint32)
            return self._init_params(jax.random.key(seed, impl=param_prng_impl))

        if params_on == "device":
            return jax.jit(lambda r: self._state_from_params(draw(r), r), out_shardings=self.state_shardings)(rng)
        if jax.process_count() > 1:
            raise ValueError(f"Trainer.init(params_on='host') is single-process; this job has "
                             f"{jax.process_count()} processes: use params_on='device'")
        try:
            cpu = jax.devices("cpu")[0]
        except RuntimeError as e:
            raise ValueError(f"Trainer.init(params_on='host') needs jax's CPU backend ({e}); include 'cpu' in "
                             "JAX_PLATFORMS (e.g. JAX_PLATFORMS=cuda,cpu) or use params_on='device'") from e
        host_rng = jax.device_put(rng, cpu)  # committed to the CPU: the draw below runs there
        with jax.default_device(cpu):  # and so does anything the trace makes without a device
            host_params = jax.jit(draw)(host_rng)
        params = jax.device_put(host_params, self.state_shardings.params)
        return jax.jit(self._state_from_params, out_shardings=self.state_shardings, donate_argnums=0)(params, rng)

    def init_from(self, source: str, rng) -> state_lib.TrainState:
        """Fresh state (step 0, new optimizer state) whose params come from ``--train.init-from``:
        comma-separated sources, applied in order.

        * a previous stage's checkpoint dir (``train.workdir`` of stage 1/2): ALL params;
        * a Cosmos-Predict2.5 DiT checkpoint file (.safetensors/.pt, official or diffusers layout): ``video``;
        * a Wan2.1 VAE checkpoint file: ``vae``.

        When the first source is a checkpoint dir the random init is skipped altogether (it would be
        overwritten: compiling it is most of a small run's start-up); otherwise the groups no file covers
        keep a fresh random init. The optimizer state and the EMA (if on) are built from the loaded
        params, so an EMA starts at the previous stage's weights, not at the random init.
        """
        sources = [x for x in source.split(",") if x]
        if sources and (Path(sources[0]) / ckpt_lib.CKPT_SUBDIR).is_dir():
            params = {}
        else:
            params = dict(self.init(rng).params)
        params = self._load_params(sources, params)
        return jax.jit(self._state_from_params, out_shardings=self.state_shardings, donate_argnums=0)(params, rng)

    def _load_params(self, sources: list[str], params: dict) -> dict:
        params = dict(params)
        for src in sources:
            path = Path(src)
            if (path / ckpt_lib.CKPT_SUBDIR).is_dir():
                ck = ckpt_lib.Checkpointer(path, read_only=True, async_save=False)
                try:
                    params = dict(ck.restore_params(self.abstract_state.params))
                except Exception as e:  # noqa: BLE001 - re-raised with the fix
                    raise ValueError(
                        f"--train.init-from {src}: its params do not match this model ({type(e).__name__}: "
                        f"{str(e)[:400]}); the checkpoint must come from the same model config") from e
                finally:
                    ck.close()
            elif path.is_file():
                group, tree = _convert_torch(path, self.cfg)
                target = self.abstract_state.params[group]
                params[group] = jax.tree.map(lambda a, t: jax.device_put(np.asarray(a, t.dtype), t.sharding),
                                             nn.unbox(tree), target)
            else:
                raise FileNotFoundError(
                    f"--train.init-from {src}: neither a wam_jax checkpoint dir (no {ckpt_lib.CKPT_SUBDIR}/ inside) "
                    "nor a Cosmos DiT / Wan VAE checkpoint file; pass the previous stage's train.workdir or the "
                    "torch checkpoint files (comma-separated)")
        return params

    def jitted(self, batch_spec: Mapping[str, Any]):
        spec = {k: (tuple(v.shape), str(v.dtype)) for k, v in batch_spec.items()}
        if self._jit_step is None or spec != self._batch_spec:
            self._batch_spec = spec
            self._jit_step = step_lib.jit_train_step(self.step_fn, self.mesh, self.state_shardings, batch_spec)
        return self._jit_step

    def lower(self, batch_spec: Mapping[str, jax.ShapeDtypeStruct]):
        """AOT-lower the step on abstract inputs (plans)."""
        rng = jax.ShapeDtypeStruct((2,), jnp.uint32)
        return self.jitted(batch_spec).lower(self.abstract_state, dict(batch_spec), rng, self.table_spec)


def _convert_torch(path: Path, cfg: configs.Config) -> tuple[str, Any]:
    """A torch checkpoint file -> ("video" | "vae", params) through ``wam_jax.convert`` (strict)."""
    from wam_jax.convert.common import load_state_dict
    from wam_jax.convert.cosmos_dit import convert_dit, detect_dit_layout
    from wam_jax.convert.wan_vae import convert_vae

    sd = load_state_dict(path)
    try:
        detect_dit_layout(sd)
        return "video", convert_dit(sd, cfg.model.video)["params"]
    except (KeyError, ValueError):
        return "vae", convert_vae(sd, cfg.model.vae)["params"]


# ------------------------------------------------------------------------------------ data plumbing
def _prompt_table(cfg: configs.Config, stage: int, data_factory):
    from wam_jax.models.text import build_prompt_table

    if data_factory is not None and hasattr(data_factory, "prompts"):
        prompts, where = list(data_factory.prompts), "the data factory"
    else:
        from wam_jax.data.loader import collect_prompts, stage_roots

        roots = stage_roots(cfg, stage)
        prompts, where = collect_prompts(roots, include_empty=cfg.data.prompt_dropout > 0), f"datasets {roots}"
    if not prompts:
        raise ValueError(f"stage {stage}: {where} hold no task prompts")
    return build_prompt_table(prompts, cfg.model.text, cfg.model.text.cache_path or None)


def _make_data(cfg, stage, prompts, data_factory):
    if data_factory is not None:
        return data_factory(cfg, stage, prompts, process_index=jax.process_index(),
                            process_count=jax.process_count())
    from wam_jax.data.loader import make_iterator

    return make_iterator(cfg, stage, prompts, process_index=jax.process_index(), process_count=jax.process_count())


def _norm_stats(stage: int, data_iter):
    """The iterator's ``norm_stats`` ({embodiment: {column: KeyStats}}), saved with every checkpoint."""
    if stage == 1:
        return None
    return getattr(data_iter, "norm_stats", None)


# ------------------------------------------------------------------------------------------- the loop
def run_stage(cfg: configs.Config, stage: int, *, data_factory: Callable | None = None,
              max_steps: int | None = None, model=None) -> str:
    """Train ``stage`` to ``cfg.train.stageN.steps`` (or ``max_steps`` this call); returns the checkpoint dir.

    ``data_factory(cfg, stage, prompts, process_index=, process_count=)`` replaces
    ``wam_jax.data.loader.make_iterator`` (tests/benchmarks); it may carry ``prompts`` and ``norm_stats``.
    """
    sharding.initialize_distributed()
    tc = cfg.train
    sc = tc.stage(stage)
    workdir = Path(tc.workdir).absolute()
    mesh = sharding.make_mesh(cfg.mesh)
    table = _prompt_table(cfg, stage, data_factory)
    table_arr = jax.device_put(jnp.asarray(table.table), sharding.replicated(mesh))
    trainer = Trainer(cfg, stage, mesh, jax.ShapeDtypeStruct(table_arr.shape, table_arr.dtype), model=model)
    data_iter = _make_data(cfg, stage, list(table.prompts), data_factory)
    if tc.ckpt_every < 1:
        raise ValueError(f"train.ckpt_every must be >= 1, got {tc.ckpt_every}")
    ck = ckpt_lib.Checkpointer(workdir, keep=tc.keep_checkpoints)

    if ck.latest_step() is not None:
        state, meta, data_state = ck.restore(trainer.abstract_state)
        if meta.get("stage", stage) != stage:
            raise ValueError(f"{workdir} holds a stage-{meta.get('stage')} run; use a fresh train.workdir "
                             f"for stage {stage} and pass the old one as --train.init-from")
        if data_state is None:
            raise FileNotFoundError(f"{workdir}: checkpoint step {int(state.step)} has no data-iterator state "
                                    f"for process {jax.process_index()}; cannot resume the data order exactly")
        data_iter.set_state(data_state)
        print(f"[train] resumed stage {stage} from {workdir} at step {int(state.step)}", flush=True)
    else:
        if tc.init_from:
            state = trainer.init_from(tc.init_from, jax.random.PRNGKey(tc.seed))
            print(f"[train] stage {stage}: params initialised from {tc.init_from}", flush=True)
        else:
            state = trainer.init(jax.random.PRNGKey(tc.seed))
    ckpt_lib.save_assets(workdir, cfg, norm_stats=_norm_stats(stage, data_iter), prompt_table=table,
                         motion_vocab=getattr(data_iter, "motion_vocab", None))

    start = int(state.step)
    end = sc.steps if max_steps is None else min(sc.steps, start + max_steps)
    n_dev = jax.device_count()
    peak = metrics_lib.peak_flops(jax.devices()[0].device_kind, cfg.model.compute_dtype)
    flops = metrics_lib.train_flops_per_sample(cfg, stage).total  # VAE excluded from the live MFU
    tokens = metrics_lib.tokens_per_sample(cfg)
    meta = {"stage": stage, "config": configs.to_dict(cfg)}
    writer = _writer(workdir)
    from wam_jax.log import progress

    bar = progress(total=end - start, desc=f"stage {stage}", initial=0) if jax.process_index() == 0 else None
    t_last, n_since = time.perf_counter(), 0
    kill_at = _debug_kill_step()

    def logs(s: int) -> bool:
        return (s + 1) % tc.log_every == 0 or s + 1 == end

    def saves(s: int) -> bool:
        return (s + 1) % tc.ckpt_every == 0 or s + 1 == end

    def boundary(s: int) -> bool:  # a step whose outputs are used on the host right away
        return logs(s) or saves(s) or kill_at == s + 1

    def finish(s: int, m: dict, host: dict) -> None:
        """Everything after step ``s`` that needs its results: the finite check (waits for the step),
        the kill hook, metrics, the checkpoint."""
        nonlocal t_last, n_since
        finite = bool(m["finite"])  # one scalar sync per step: the guard must see every step
        if not finite:
            raise NonFiniteError(s, s, {k: float(v) for k, v in m.items()})
        if kill_at == s + 1:
            os.kill(os.getpid(), 9)  # test hook: behave exactly like an external kill -9
        if logs(s):
            vals = {k: float(v) for k, v in m.items()}
            dt = (time.perf_counter() - t_last) / max(n_since, 1)
            gb = host["frames"].shape[0] * jax.process_count()
            vals.update({k: v for k, v in metrics_lib.throughput(dt, gb, flops, n_dev, peak, tokens).items()
                         if k in ("step_time_s", "samples_per_s", "tokens_per_s", "mfu") and math.isfinite(v)})
            if writer is not None:
                writer.write(s + 1, vals)
            t_last, n_since = time.perf_counter(), 0
        if saves(s):
            ck.save(s + 1, state, data_state=data_iter.get_state(), meta=meta)
        if bar is not None:
            bar.update(1)

    # Steps run one ahead of the host: step s is dispatched before step s - 1's finite flag is read, so
    # the host's per-step work (the next batch, argument handling, XLA's per-run command-buffer setup:
    # ~50 ms of an idle GPU per stage-2 step on an H200 when each step waited for the last) overlaps the
    # device. A boundary step (log, checkpoint, last, kill hook) is finished at once, so a checkpoint is
    # saved from its own state and data position, and a non-finite step is still reported before any
    # later step is saved (the step's guard kept the state unchanged meanwhile).
    pending: tuple | None = None
    try:
        for s in range(start, end):
            raw = next(data_iter)
            host = select_batch(raw, stage, where=f"data batch {s}")
            _check_prompt_ids(host["prompt_id"], table_arr.shape[0], s)
            gbatch = sharding.host_batch_to_global(host, mesh)
            rng = jax.random.fold_in(state.rng, s)
            state, m = trainer.jitted(gbatch)(state, gbatch, rng, table_arr)
            n_since += 1
            if pending is not None:
                finish(*pending)
                pending = None
            if boundary(s):
                finish(s, m, host)
            else:
                pending = (s, m, host)
    finally:
        if bar is not None:
            bar.close()
        ck.close()
        if writer is not None:
            writer.close()
    if jax.process_count() > 1:  # leave together: no host reaches the shutdown barrier minutes early
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(f"wam_jax.run_stage.{stage}.end")
    return str(workdir)


def _debug_kill_step() -> int | None:
    v = os.environ.get("WAM_DEBUG_SIGKILL_AT_STEP")
    return int(v) if v else None


def _check_prompt_ids(ids: np.ndarray, n: int, step: int) -> None:
    if ids.size and (ids.min() < 0 or ids.max() >= n):
        raise ValueError(f"data batch {step}: prompt_id out of range [0, {n}) (got {ids.min()}..{ids.max()}); "
                         "the loader and the prompt table disagree on the prompt list")


def _writer(workdir: Path):
    if jax.process_index() != 0:
        return None
    from wam_jax.log import MetricWriter

    return MetricWriter(str(workdir))


def main_stage(stage: int, argv: list[str] | None = None) -> str:
    """Entry point of ``python -m experiments.stageN [--config NAME] [overrides]``."""
    from wam_jax.cli import parse_config

    cfg = parse_config(argv, default_preset="tiny", description=f"Train MotionWAM stage {stage}.")
    out = run_stage(cfg, stage)
    print(f"[train] stage {stage} checkpoint dir: {out}", flush=True)
    return out
