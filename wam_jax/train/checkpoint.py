"""Checkpoints: orbax ``CheckpointManager`` (async, every N steps, keep K) + human-readable run assets.

Layout of a checkpoint directory (= the stage's ``train.workdir``)::

    <dir>/config.json            resolved Config of the run (configs.to_json)
    <dir>/norm_stats.json        {embodiment: {column: KeyStats}} (wam_jax.data.stats format; stages 2/3)
    <dir>/prompt_table.json/.npy prompt table (``wam_jax.models.text.PromptTable.save``)
    <dir>/motion_vocab.json      motion-token vocabulary, when one was built
    <dir>/checkpoints/<step>/    orbax items: params, train_state (step, opt_state, ema, rng), meta (JSON)
    <dir>/data_state/<step>/process_<i>.json   each host's data-iterator state at that step

Orbax writes each step into a temporary directory and renames it when every item is complete, so
``latest_step()`` only ever sees complete checkpoints: a crash or ``kill -9`` during a save leaves the
previous one restorable (the tmp dir is cleaned up by the next manager). Arrays are restored onto
whatever shardings the caller's abstract target carries, so a checkpoint written on one mesh restores on
any other (128 -> 32 -> 8 GPUs, or 1 device for the policy: :func:`load_for_inference`).
"""

from __future__ import annotations

import base64
import json
import logging
import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import jax
import numpy as np
import orbax.checkpoint as ocp

from wam_jax import configs

log = logging.getLogger(__name__)

CKPT_SUBDIR = "checkpoints"
DATA_SUBDIR = "data_state"
CONFIG_JSON = "config.json"
NORM_STATS_JSON = "norm_stats.json"
PROMPT_TABLE = "prompt_table"
MOTION_VOCAB_JSON = "motion_vocab.json"
ITEMS = ("params", "train_state", "meta")


# ------------------------------------------------------------------------------------- JSON helpers
def _to_jsonable(x: Any) -> Any:
    if isinstance(x, bytes):
        return {"__bytes__": base64.b64encode(x).decode()}
    if isinstance(x, np.ndarray):
        return {"__ndarray__": x.tolist(), "dtype": str(x.dtype)}
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, Mapping):
        return {str(k): _to_jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_to_jsonable(v) for v in x]
    return x


def _from_jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        if set(x) == {"__bytes__"}:
            return base64.b64decode(x["__bytes__"])
        if set(x) == {"__ndarray__", "dtype"}:
            return np.asarray(x["__ndarray__"], dtype=x["dtype"])
        return {k: _from_jsonable(v) for k, v in x.items()}
    if isinstance(x, list):
        return [_from_jsonable(v) for v in x]
    return x


def write_json(path: str | os.PathLike, obj: Any) -> None:
    """Atomic JSON write (tmp file + rename), process 0 only is the caller's business."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_to_jsonable(obj), indent=2, sort_keys=True))
    os.replace(tmp, path)


def read_json(path: str | os.PathLike) -> Any:
    return _from_jsonable(json.loads(Path(path).read_text()))


# ------------------------------------------------------------------------------------ manager
class Checkpointer:
    """Thin wrapper over ``ocp.CheckpointManager`` with the items this project saves."""

    def __init__(self, workdir: str | os.PathLike, *, keep: int = 2, async_save: bool = True,
                 read_only: bool = False):
        self.workdir = Path(workdir).absolute()
        if keep < 1:
            raise ValueError(f"checkpointing needs train.keep_checkpoints >= 1, got {keep}")
        opts = ocp.CheckpointManagerOptions(
            save_interval_steps=0 if read_only else 1, max_to_keep=None if read_only else keep,
            create=not read_only,
            enable_async_checkpointing=async_save, cleanup_tmp_directories=not read_only, read_only=read_only,
        )
        ckdir = self.workdir / CKPT_SUBDIR
        if read_only and not ckdir.is_dir():
            raise FileNotFoundError(
                f"{self.workdir} holds no checkpoints ({ckdir} is missing); pass the `train.workdir` of a "
                "finished stage (the directory `run_stage` returned)")
        handlers = {"params": ocp.StandardCheckpointHandler(), "train_state": ocp.StandardCheckpointHandler(),
                    "meta": ocp.JsonCheckpointHandler()}
        self.mngr = ocp.CheckpointManager(ckdir, options=opts, item_handlers=handlers)

    # -- queries
    def latest_step(self) -> int | None:
        return self.mngr.latest_step()

    def all_steps(self) -> list[int]:
        return list(self.mngr.all_steps())

    # -- save
    def save(self, step: int, state, *, data_state: Any = None, meta: Mapping[str, Any] | None = None) -> bool:
        """Save ``state`` (a TrainState) at ``step`` (the caller decides when: every ``train.ckpt_every``
        steps and at the end). Blocks only while arrays are copied to host; files are written in the
        background, and the previous async save is finished first."""
        if step in self.mngr.all_steps():
            return False
        if data_state is not None:
            write_json(self.workdir / DATA_SUBDIR / str(step) / f"process_{jax.process_index()}.json",
                       {"step": step, "state": data_state})
        train_state = {"step": state.step, "opt_state": state.opt_state, "ema": state.ema, "rng": state.rng}
        meta = {"step": int(step), **(meta or {})}
        ok = self.mngr.save(step, args=ocp.args.Composite(
            params=ocp.args.StandardSave(state.params),
            train_state=ocp.args.StandardSave(train_state),
            meta=ocp.args.JsonSave(_to_jsonable(meta)),
        ), force=True)
        self._prune_data_states()
        return ok

    def _prune_data_states(self) -> None:
        root = self.workdir / DATA_SUBDIR
        if not root.is_dir() or jax.process_index() != 0:
            return
        keep = {str(s) for s in self.mngr.all_steps()}
        # steps being saved right now are not in all_steps yet: keep anything newer than the latest.
        latest = self.mngr.latest_step() or -1
        for d in root.iterdir():
            if d.name not in keep and d.name.isdigit() and int(d.name) < latest:
                shutil.rmtree(d, ignore_errors=True)

    def wait(self) -> None:
        self.mngr.wait_until_finished()

    def close(self) -> None:
        self.mngr.wait_until_finished()
        self.mngr.close()

    # -- restore
    def restore(self, abstract_state, step: int | None = None):
        """Restore ``(state, meta, data_state)`` at ``step`` (default latest) onto the shardings carried
        by ``abstract_state`` (a TrainState of ``jax.ShapeDtypeStruct`` with ``sharding``)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no complete checkpoint in {self.workdir / CKPT_SUBDIR}")
        a = abstract_state
        target_ts = {"step": a.step, "opt_state": a.opt_state, "ema": a.ema, "rng": a.rng}
        r = self.mngr.restore(step, args=ocp.args.Composite(
            params=ocp.args.StandardRestore(a.params),
            train_state=ocp.args.StandardRestore(target_ts),
            meta=ocp.args.JsonRestore(),
        ))
        ts = r["train_state"]
        state = a.replace(step=ts["step"], params=r["params"], opt_state=ts["opt_state"], ema=ts["ema"],
                          rng=ts["rng"])
        data_path = self.workdir / DATA_SUBDIR / str(step) / f"process_{jax.process_index()}.json"
        data_state = read_json(data_path)["state"] if data_path.exists() else None
        return state, _from_jsonable(r["meta"]), data_state

    def restore_params(self, abstract_params=None, step: int | None = None):
        """Only the params item (what the next stage and the policy need)."""
        step = self.latest_step() if step is None else step
        if step is None:
            raise FileNotFoundError(f"no complete checkpoint in {self.workdir / CKPT_SUBDIR}")
        args = ocp.args.StandardRestore(abstract_params) if abstract_params is not None else \
            ocp.args.StandardRestore()
        return self.mngr.restore(step, args=ocp.args.Composite(params=args))["params"]


# ------------------------------------------------------------------------------------ run assets
def save_assets(workdir: str | os.PathLike, cfg: configs.Config, *, norm_stats: Any = None,
                prompt_table: Any = None, motion_vocab: Any = None) -> None:
    """Write the human-readable run assets (process 0 only)."""
    if jax.process_index() != 0:
        return
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    (workdir / CONFIG_JSON).write_text(configs.to_json(cfg))
    if norm_stats is not None:
        from wam_jax.data.stats import save_norm_stats

        save_norm_stats(workdir / NORM_STATS_JSON, norm_stats)
    if prompt_table is not None:
        save_prompt_table(prompt_table, workdir)
    if motion_vocab is not None:
        write_json(workdir / MOTION_VOCAB_JSON, motion_vocab)


def save_prompt_table(table: Any, workdir: Path) -> None:
    """``PromptTable.save``: ``prompt_table.json`` + ``prompt_table.npy`` in the checkpoint dir."""
    table.save(workdir)


def load_prompt_table(workdir: Path):
    from wam_jax.models.text import PromptTable

    return PromptTable.load(workdir)


def load_config(workdir: str | os.PathLike) -> configs.Config:
    p = Path(workdir) / CONFIG_JSON
    if not p.exists():
        raise FileNotFoundError(f"{p} is missing: {workdir} is not a wam_jax checkpoint directory")
    return configs.config_from_json(p.read_text())


def load_for_inference(workdir: str | os.PathLike, *, step: int | None = None, use_ema: bool = True):
    """``(cfg, params, extras)`` for the policy: params of the latest (or ``step``) checkpoint on the
    default device (numpy-free jax arrays), EMA weights substituted for their groups when present and
    ``use_ema``; extras = ``{"norm_stats", "prompt_table", "motion_vocab", "step"}`` (None when absent)."""
    workdir = Path(workdir)
    cfg = load_config(workdir)
    ck = Checkpointer(workdir, read_only=True, async_save=False)
    step = ck.latest_step() if step is None else step
    if step is None:
        raise FileNotFoundError(f"no complete checkpoint under {workdir / CKPT_SUBDIR}")
    dev = jax.sharding.SingleDeviceSharding(jax.devices()[0])
    meta_params = ck.mngr.item_metadata(step)["params"]
    abstract = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=dev), meta_params)
    params = ck.restore_params(abstract, step)
    if use_ema:
        ts_meta = ck.mngr.item_metadata(step)["train_state"]
        ema_meta = ts_meta.get("ema") if hasattr(ts_meta, "get") else None
        if ema_meta:
            target = jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=dev), dict(ts_meta))
            ts = ck.mngr.restore(step, args=ocp.args.Composite(
                train_state=ocp.args.StandardRestore(target)))["train_state"]
            params = {**params, **ts["ema"]}
    ck.close()
    extras: dict[str, Any] = {"step": int(step), "norm_stats": None, "prompt_table": None, "motion_vocab": None}
    if (workdir / NORM_STATS_JSON).exists():
        from wam_jax.data.stats import load_norm_stats

        extras["norm_stats"] = load_norm_stats(workdir / NORM_STATS_JSON)
    if (workdir / (PROMPT_TABLE + ".json")).exists():
        extras["prompt_table"] = load_prompt_table(workdir)
    if (workdir / MOTION_VOCAB_JSON).exists():
        extras["motion_vocab"] = read_json(workdir / MOTION_VOCAB_JSON)
    return cfg, params, extras
