"""grain input pipeline: LeRobot sources -> windows -> per-host batches, with checkpointable state.

Pipeline (one per host)::

    per source: MapDataset.source((src, episode, t) records).shuffle(seed).repeat()   # reshuffled per epoch
    MapDataset.mix(sources, weights)            # deterministic interleave by weight
      [process_index::process_count]            # per-host slice of the one global stream
      .map(SampleBuilder)                       # decode the frame window, state, action chunk, prompt id
      .to_iter_dataset(ReadOptions(threads))    # parallel reads
      .batch(per_host_batch, drop_remainder)    # numpy dict of TEAM.md's batch layout
      [.mp_prefetch(workers)]

A sample at step ``t`` of an episode of length ``L`` (stride ``s`` source frames, ``F`` frames, horizon
``H``): frames ``t + s*k`` clipped to ``L-1`` (frame 0 = conditioning frame), state at ``t``, actions
``t..t+H-1`` with the last step repeated past the end for absolute parts and zeros for relative ones
(GR00T's padding). Every step of every episode is a window start. Episodes shorter than the frame span
``(F-1)*s+1`` are an error (or skipped and reported with ``data.skip_short_episodes``).

The iterator state (:meth:`DataIterator.get_state`) is grain's index-based state: restoring it yields
exactly the batches the interrupted run would have seen.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import grain
import numpy as np

from wam_jax.data.lerobot import DatasetError, LeRobotDataset
from wam_jax.data.mixture import Source, is_dataset, resolve_sources
from wam_jax.data.stats import dataset_stats_cached, load_norm_stats, merge_stats
from wam_jax.data.transforms import EmbodimentSpec, get_embodiment


def collect_prompts(dataset_roots, *, include_empty: bool = False) -> list[str]:
    """Sorted unique task strings of the datasets (a root may also be a folder of datasets)."""
    prompts: set[str] = {""} if include_empty else set()
    for r in dataset_roots:
        r = Path(r)
        roots = [r] if is_dataset(r) else (sorted(d for d in r.iterdir() if is_dataset(d)) if r.is_dir() else [])
        if not roots:
            why = "does not exist" if not r.exists() else "is neither a LeRobot dataset nor a folder of them"
            raise FileNotFoundError(f"collect_prompts: {r} {why}; build the default data with "
                                    "`python -m experiments.make_default_data` or fix the dataset path")
        for d in roots:
            prompts.update(LeRobotDataset(d).tasks.values())
    return sorted(prompts)


def stage_roots(cfg, stage: int) -> list[str]:
    """Dataset roots a stage reads (mixture presets resolved): pass them to :func:`collect_prompts`."""
    return [s.path for s in resolve_sources(cfg.data, stage)]


@dataclass(frozen=True)
class Window:
    num_frames: int
    stride: int
    horizon: int
    image_size: int

    @property
    def span(self) -> int:
        return (self.num_frames - 1) * self.stride + 1


class WindowIndex:
    """Random-access list of window starts ``(src, episode, t)`` over a source's episodes, O(#episodes)
    memory (a cumulative-length table, not one record per frame): stage-1 mixtures hold millions of frames."""

    def __init__(self, src: int, episodes: np.ndarray, lengths: np.ndarray):
        self.src = int(src)
        self.episodes = np.asarray(episodes, np.int64)
        self.cum = np.concatenate([[0], np.cumsum(np.asarray(lengths, np.int64))])

    def __len__(self) -> int:
        return int(self.cum[-1])

    def __getitem__(self, i: int):
        i = int(i)
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = int(np.searchsorted(self.cum, i, side="right")) - 1
        return (self.src, int(self.episodes[k]), i - int(self.cum[k]))

    def __repr__(self) -> str:
        return f"WindowIndex(src={self.src}, episodes={len(self.episodes)}, windows={len(self)})"


class SampleBuilder:
    """(src, episode, t) -> one sample dict (unbatched). Picklable (for grain worker processes)."""

    def __init__(self, stage: int, readers: list[LeRobotDataset], windows: list[Window], video_keys: list[str],
                 specs: list[EmbodimentSpec | None], stats: dict, prompt_index: dict[str, int]):
        self.stage, self.readers, self.windows, self.video_keys = stage, readers, windows, video_keys
        self.specs, self.stats, self.prompt_index = specs, stats, prompt_index
        self._normalizers: dict[int, tuple] = {}  # src -> (state fn, action fn), stats read once

    def __getstate__(self) -> dict:
        # the compiled normalizers are closures (not picklable): a grain worker builds its own
        return {**self.__dict__, "_normalizers": {}}

    def _normalizers_for(self, src: int) -> tuple:
        if src not in self._normalizers:
            spec, stats = self.specs[src], self.stats[self.specs[src].name]
            self._normalizers[src] = spec.state_normalizer(stats), spec.action_normalizer(stats)
        return self._normalizers[src]

    def __repr__(self) -> str:
        return f"SampleBuilder(stage={self.stage}, sources={[r.root.name for r in self.readers]})"

    def __call__(self, rec) -> dict:
        src, ep, t = (int(x) for x in rec)
        ds, win = self.readers[src], self.windows[src]
        length = ds.episode(ep).length
        fidx = np.minimum(t + win.stride * np.arange(win.num_frames), length - 1)
        frames = ds.read_frames(ep, self.video_keys[src], fidx, size=win.image_size)
        if frames.shape[1:] != (win.image_size, win.image_size, 3):
            raise DatasetError(f"dataset {ds.root}: episode {ep}: frames decoded as {frames.shape[1:]}, expected "
                               f"({win.image_size}, {win.image_size}, 3)")
        cols = ds.episode_columns(ep)
        task = ds.task_of(int(cols["task_index"][t])) if "task_index" in cols else (ds.episode(ep).tasks or ("",))[0]
        if task not in self.prompt_index:
            raise KeyError(f"dataset {ds.root}: episode {ep}: prompt {task!r} is not in the prompt table; build the "
                           "table from wam_jax.data.loader.collect_prompts(<all dataset roots>)")
        out = {"frames": frames, "prompt_id": np.int32(self.prompt_index[task])}
        if self.stage == 1:
            return out
        spec = self.specs[src]
        normalize_state, normalize_actions = self._normalizers_for(src)
        keys = set(spec.state_keys) | set(spec.action_keys)
        c = ds.episode_columns(ep, sorted(keys))
        aidx = t + np.arange(win.horizon)
        valid = aidx < length
        aidx = np.minimum(aidx, length - 1)
        raw_act = {k: np.array(c[k][aidx], np.float64) for k in spec.action_keys}
        for p in spec.action:  # relative signals: zero past the episode end (absolute ones repeat)
            if p.relative:
                raw_act[p.key][~valid, p.start:p.end] = 0.0
        state = normalize_state({k: c[k][t] for k in spec.state_keys})
        actions = normalize_actions(raw_act)
        out.update(state=state, state_mask=spec.state_mask(), actions=actions,
                   action_mask=spec.action_mask(win.horizon),
                   embodiment_id=np.int32(spec.slot))
        return out


class PromptDropout(grain.transforms.RandomMap):
    def __init__(self, rate: float, empty_id: int):
        self.rate, self.empty_id = rate, empty_id

    def random_map(self, x, rng):
        if rng.uniform() < self.rate:
            x = dict(x, prompt_id=np.int32(self.empty_id))
        return x


class DataIterator:
    """Iterator of per-host batches; ``get_state``/``set_state`` round-trip through JSON."""

    def __init__(self, dataset: grain.IterDataset, info: dict, norm_stats: dict, specs: dict, batch_size: int):
        self._dataset = dataset
        self._it = iter(dataset)
        self.info, self.norm_stats, self.specs, self.batch_size = info, norm_stats, specs, batch_size

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        return next(self._it)

    def get_state(self) -> dict:
        return {"format": "wam_jax.data_iterator/1", "grain": self._it.get_state(), "info": self.info}

    def set_state(self, state: dict) -> None:
        if state.get("format") != "wam_jax.data_iterator/1":
            raise ValueError(f"data iterator state has format {state.get('format')!r}, expected wam_jax.data_iterator/1")
        saved = state.get("info", {}).get("sources")
        if saved is not None and saved != self.info["sources"]:
            raise ValueError(f"data iterator state was saved for sources {saved}, but this run reads "
                             f"{self.info['sources']}; resume with the same data config")
        self._it.set_state(state["grain"])

    def close(self) -> None:
        close = getattr(self._it, "close", None)
        if close:
            close()


def _stride(cfg, fps: float) -> int:
    if cfg.data.frame_stride_seconds > 0:
        return max(1, int(round(cfg.data.frame_stride_seconds * fps)))
    return int(cfg.model.wam.frame_stride)


def _embodiment_for(ds: LeRobotDataset, src: Source, cfg) -> EmbodimentSpec:
    name = src.embodiment or ds.embodiment or cfg.data.embodiment
    try:
        spec = get_embodiment(name)
    except KeyError as e:
        raise DatasetError(f"dataset {ds.root}: {e}") from e
    return spec.with_normalization(cfg.data.normalization)


def check_spec(ds: LeRobotDataset, spec: EmbodimentSpec) -> None:
    """Every column the spec reads exists in the dataset with enough dims (from meta/info.json), so a
    mismatched dataset fails before training starts, naming dataset, key and spec."""
    for what, parts in (("state", spec.state), ("action", spec.action)):
        for p in parts:
            try:
                col, sl = ds.resolve_key(p.key)
            except DatasetError as e:
                raise DatasetError(f"{e} (embodiment {spec.name} {what} part {p.name or p.key!r})") from e
            dim = ds.feature_dim(col) if sl is None else sl.stop - sl.start
            if dim < p.end:
                raise DatasetError(
                    f"dataset {ds.root}: {what} key {p.key!r} has {dim} dims (meta/info.json shape "
                    f"{ds.features[col].get('shape')}) but embodiment {spec.name} part {p.name or p.key!r} reads "
                    f"[{p.start}, {p.end}); tag the dataset with the right embodiment (meta/info.json "
                    "'embodiment') or fix the spec")


def build_dataset(cfg, stage: int, prompts, *, process_index: int = 0, process_count: int = 1,
                  batch_size: int | None = None, sources: list[Source] | None = None):
    """The grain IterDataset for ``stage`` plus its info, norm stats and embodiment specs."""
    if stage not in (1, 2, 3):
        raise ValueError(f"stage must be 1, 2 or 3, got {stage}")
    if not 0 <= process_index < process_count:
        raise ValueError(f"process_index {process_index} not in [0, {process_count})")
    if batch_size is None:
        import jax

        batch_size = cfg.data.per_device_batch * jax.local_device_count()
    sources = sources if sources is not None else resolve_sources(cfg.data, stage)
    wam = cfg.model.wam
    horizon = cfg.model.motion.horizon
    readers, windows, vkeys, specs, records, weights, report = [], [], [], [], [], [], []
    for i, src in enumerate(sources):
        ds = LeRobotDataset(src.path)
        spec = _embodiment_for(ds, src, cfg) if stage > 1 else None
        if spec is not None and spec.slot >= cfg.model.motion.num_embodiments:
            raise ValueError(f"dataset {ds.root}: embodiment {spec.name} has slot {spec.slot} >= "
                             f"model.motion.num_embodiments {cfg.model.motion.num_embodiments}")
        if spec is not None:
            check_spec(ds, spec)
        preferred = cfg.data.video_key or (spec.video_key if spec else None) or \
            (get_embodiment(ds.embodiment).video_key if ds.embodiment else None)
        vkey = ds.video_key_for(preferred)
        win = Window(wam.num_frames, _stride(cfg, ds.fps), horizon, wam.image_size)
        keep = [e for e in ds.episodes if e.length >= win.span]
        short = [e.index for e in ds.episodes if e.length < win.span]
        if short and not cfg.data.skip_short_episodes:
            raise DatasetError(f"dataset {ds.root}: episodes {short[:10]} are shorter than the frame window "
                               f"({win.num_frames} frames at stride {win.stride} = {win.span} frames); drop them, "
                               "lower model.wam.num_frames / frame_stride, or set --data.skip-short-episodes")
        if short:
            print(f"[data] {ds.root}: skipping {len(short)} episodes shorter than {win.span} frames: {short[:10]}")
        if not keep:
            raise DatasetError(f"dataset {ds.root}: no episode is long enough for the {win.span}-frame window")
        readers.append(ds)
        windows.append(win)
        vkeys.append(vkey)
        specs.append(spec)
        records.append(WindowIndex(i, [e.index for e in keep], [e.length for e in keep]))
        weights.append(src.weight)
        report.append({"name": src.name, "path": str(ds.root), "weight": round(float(src.weight), 6),
                       "embodiment": spec.name if spec else None, "stride": win.stride, "fps": ds.fps,
                       "episodes": ds.num_episodes, "windows": int(len(records[-1]))})

    norm_stats: dict = {}
    spec_by_name = {s.name: s for s in specs if s is not None}
    if stage > 1:
        if cfg.data.norm_stats_path:
            norm_stats = load_norm_stats(cfg.data.norm_stats_path)
            missing = sorted(set(spec_by_name) - set(norm_stats))
            if missing:
                raise KeyError(f"norm stats {cfg.data.norm_stats_path} lack embodiments {missing}")
        else:
            per: dict[str, list] = {}
            for ds, spec in zip(readers, specs, strict=True):
                per.setdefault(spec.name, []).append(dataset_stats_cached(ds, spec.name))
            for name, lst in per.items():
                keys = set().union(*[set(d) for d in lst])
                norm_stats[name] = {k: merge_stats([d[k] for d in lst if k in d]) for k in keys}

    prompt_index = {p: i for i, p in enumerate(prompts)}
    builder = SampleBuilder(stage, readers, windows, vkeys, specs, norm_stats, prompt_index)
    seed = int(cfg.data.shuffle_seed)
    comps = [grain.MapDataset.source(r).shuffle(seed=seed + 7919 * i).repeat(None) for i, r in enumerate(records)]
    ds = comps[0] if len(comps) == 1 else grain.MapDataset.mix(comps, weights=weights)
    if process_count > 1:
        ds = ds[process_index::process_count]
    ds = ds.map(builder)
    if cfg.data.prompt_dropout > 0:
        if "" not in prompt_index:
            raise ValueError("data.prompt_dropout > 0 needs the empty prompt '' in the prompt table "
                             "(collect_prompts(..., include_empty=True))")
        ds = ds.random_map(PromptDropout(cfg.data.prompt_dropout, prompt_index[""]), seed=seed + 1)
    it = ds.to_iter_dataset(grain.ReadOptions(num_threads=max(1, cfg.data.num_threads),
                                              prefetch_buffer_size=max(4, 2 * batch_size)))
    it = it.batch(batch_size, drop_remainder=True)
    if cfg.data.num_workers > 0:
        it = it.mp_prefetch(grain.MultiprocessingOptions(num_workers=cfg.data.num_workers, per_worker_buffer_size=2))
    info = {"stage": stage, "batch_size": batch_size, "process_index": process_index,
            "process_count": process_count, "sources": report}
    return it, info, norm_stats, spec_by_name


def make_iterator(cfg, stage: int, prompt_table_prompts, *, process_index: int = 0, process_count: int = 1,
                  batch_size: int | None = None, sources: list[Source] | None = None) -> DataIterator:
    """Infinite iterator of per-host batches for ``stage`` (TEAM.md batch layout).

    ``batch_size`` defaults to ``data.per_device_batch * jax.local_device_count()``. The returned
    iterator carries ``norm_stats`` ({embodiment: {column: KeyStats}}, save them in the checkpoint),
    ``specs`` ({name: EmbodimentSpec}) and ``info`` (sources, weights, strides).
    """
    it, info, stats, specs = build_dataset(cfg, stage, list(prompt_table_prompts), process_index=process_index,
                                           process_count=process_count, batch_size=batch_size, sources=sources)
    return DataIterator(it, info, stats, specs, info["batch_size"])


def describe(it: DataIterator) -> str:
    return json.dumps(it.info, indent=1)
