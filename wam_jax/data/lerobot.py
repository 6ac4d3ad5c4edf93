"""LeRobot dataset reader (v2.0, v2.1, v3.0) and writer (v2.1, v3.0), without the ``lerobot`` package.

Layouts (paths are templates from ``meta/info.json``):

* v2.x: ``data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet`` (one parquet per
  episode), ``videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4``,
  ``meta/episodes.jsonl`` ({episode_index, tasks, length}), ``meta/tasks.jsonl`` ({task_index, task}),
  ``meta/episodes_stats.jsonl`` (v2.1) or ``meta/stats.json`` (v2.0).
* v3.0: ``data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet`` (many episodes per file),
  ``videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4`` (episodes concatenated, each
  from ``videos/{key}/from_timestamp``), ``meta/episodes/chunk-*/file-*.parquet`` (one row per episode),
  ``meta/tasks.parquet`` and ``meta/stats.json``.
* GR00T's optional ``meta/modality.json`` names sub-slices of ``observation.state`` / ``action``
  (``{"state": {"left_arm": {"start": 0, "end": 7}}, ...}``); :meth:`LeRobotDataset.resolve_key`
  maps ``"state.left_arm"`` to (column, slice).

Our extension: ``meta/info.json`` may carry ``"embodiment": "<spec name>"`` (the simulator writes it).
Every error raised for bad data is a :class:`DatasetError` naming the dataset, the episode/file and a fix.
"""

from __future__ import annotations

import json
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from wam_jax.data.video import VideoError, VideoReader, probe_video

SUPPORTED_VERSIONS = ("v2.0", "v2.1", "v3.0")
DEFAULT_CHUNKS_SIZE = 1000
# Columns LeRobot adds to every frame; not features a user normally asks for.
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")


class DatasetError(ValueError):
    """Bad or inconsistent dataset content. The message names dataset, episode/file and the fix."""


@dataclass(frozen=True)
class Episode:
    """One episode's location. ``video`` maps video key -> (mp4 path, from_timestamp in seconds)."""

    index: int
    length: int
    tasks: tuple[str, ...]
    data_file: Path
    video: dict[str, tuple[Path, float]] = field(default_factory=dict)


def _read_jsonl(path: Path) -> list[dict]:
    with open(path) as f:
        return [json.loads(line) for line in f if line.strip()]


def _column_to_numpy(col: pa.ChunkedArray) -> np.ndarray:
    """Arrow column -> numpy; list/fixed-size-list columns -> (rows, dim)."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    t = arr.type
    if pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        n = len(arr)
        flat = arr.flatten().to_numpy(zero_copy_only=False)
        return flat.reshape(n, -1) if n else flat.reshape(0, 0)
    return arr.to_numpy(zero_copy_only=False)


class LeRobotDataset:
    """Random-access reader of one LeRobot dataset root.

    ``episode_columns(ep)`` returns the parquet columns of an episode as numpy arrays (cached, small);
    ``read_frames(ep, key, idx, size)`` decodes frames by index. Everything is validated against
    ``meta/info.json`` when first touched, so a bad file fails with its name, not with a wrong batch.
    """

    def __init__(self, root: str | Path, *, cache_episodes: int = 64):
        self.root = Path(root)
        self.name = self.root.name
        if not self.root.is_dir():
            raise DatasetError(f"dataset {self.root}: directory does not exist; pass the dataset root "
                               "(the folder holding meta/info.json)")
        info_path = self.root / "meta" / "info.json"
        if not info_path.is_file():
            raise DatasetError(f"dataset {self.root}: missing meta/info.json; this is not a LeRobot dataset "
                               "root (expected meta/info.json, data/, videos/)")
        try:
            self.info = json.loads(info_path.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"dataset {self.root}: meta/info.json is not valid JSON ({e})") from e
        self.version = str(self.info.get("codebase_version", ""))
        if self.version not in SUPPORTED_VERSIONS:
            raise DatasetError(f"dataset {self.root}: codebase_version {self.version!r} in meta/info.json is "
                               f"not supported; supported: {SUPPORTED_VERSIONS} (convert with lerobot's tools)")
        for k in ("fps", "features"):
            if k not in self.info:
                raise DatasetError(f"dataset {self.root}: meta/info.json lacks required key {k!r}")
        self.fps = float(self.info["fps"])
        self.features: dict[str, dict] = self.info["features"]
        self.embodiment: str | None = self.info.get("embodiment")
        self.video_keys = [k for k, v in self.features.items() if v.get("dtype") == "video"]
        self.modality = self._load_modality()
        self.tasks = self._load_tasks()
        self.episodes: list[Episode] = self._load_episodes()
        self._by_index = {e.index: i for i, e in enumerate(self.episodes)}
        self._cache: OrderedDict[int, dict[str, np.ndarray]] = OrderedDict()
        self._cache_size = cache_episodes
        self._lock = threading.Lock()
        self._files: OrderedDict[Path, pa.Table] = OrderedDict()
        self._checked_video: set[tuple[int, str]] = set()
        self._video = VideoReader()

    # ----------------------------------------------------------------------------------- metadata
    def __repr__(self) -> str:  # grain needs a stable repr for checkpointing
        return f"LeRobotDataset({str(self.root)!r})"

    def __getstate__(self):
        d = dict(self.__dict__)
        d["_cache"] = OrderedDict()
        d["_files"] = OrderedDict()
        del d["_lock"]
        return d

    def __setstate__(self, d):
        self.__dict__.update(d)
        self._lock = threading.Lock()

    def _meta(self, rel: str) -> Path:
        return self.root / "meta" / rel

    def _load_modality(self) -> dict:
        p = self._meta("modality.json")
        if not p.is_file():
            return {}
        try:
            return json.loads(p.read_text())
        except json.JSONDecodeError as e:
            raise DatasetError(f"dataset {self.root}: meta/modality.json is not valid JSON ({e})") from e

    def _load_tasks(self) -> dict[int, str]:
        if self.version.startswith("v2"):
            p = self._meta("tasks.jsonl")
            if not p.is_file():
                raise DatasetError(f"dataset {self.root}: missing meta/tasks.jsonl (one line per task: "
                                   '{"task_index": 0, "task": "..."})')
            return {int(r["task_index"]): str(r["task"]) for r in _read_jsonl(p)}
        p = self._meta("tasks.parquet")
        if not p.is_file():
            raise DatasetError(f"dataset {self.root}: missing meta/tasks.parquet (v3.0 task table)")
        t = pq.read_table(p)
        names = t.column_names
        if "task" in names:
            task_col = t.column("task").to_pylist()
        else:  # pandas writes the DataFrame index (the task string) as __index_level_0__
            idx = [n for n in names if n != "task_index"]
            if not idx:
                raise DatasetError(f"dataset {self.root}: meta/tasks.parquet has no task string column")
            task_col = t.column(idx[0]).to_pylist()
        return {int(i): str(s) for i, s in zip(t.column("task_index").to_pylist(), task_col, strict=True)}

    def _load_episodes(self) -> list[Episode]:
        if self.version.startswith("v2"):
            return self._load_episodes_v2()
        return self._load_episodes_v3()

    def _load_episodes_v2(self) -> list[Episode]:
        p = self._meta("episodes.jsonl")
        if not p.is_file():
            raise DatasetError(f"dataset {self.root}: missing meta/episodes.jsonl (one line per episode: "
                               '{"episode_index": 0, "tasks": [...], "length": N})')
        chunks = int(self.info.get("chunks_size", DEFAULT_CHUNKS_SIZE))
        data_t = self.info.get("data_path", "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet")
        video_t = self.info.get("video_path") or \
            "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        eps = []
        for r in _read_jsonl(p):
            i = int(r["episode_index"])
            fmt = {"episode_chunk": i // chunks, "episode_index": i}
            video = {k: (self.root / video_t.format(video_key=k, **fmt), 0.0) for k in self.video_keys}
            eps.append(Episode(i, int(r["length"]), tuple(r.get("tasks", ())), self.root / data_t.format(**fmt),
                               video))
        return eps

    def _load_episodes_v3(self) -> list[Episode]:
        files = sorted(self._meta("episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise DatasetError(f"dataset {self.root}: missing meta/episodes/chunk-*/file-*.parquet (v3.0 "
                               "episode table)")
        data_t = self.info.get("data_path", "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet")
        video_t = self.info.get("video_path") or "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
        eps = []
        for f in files:
            rows = pq.read_table(f).to_pylist()
            for r in rows:
                i = int(r["episode_index"])
                try:
                    data = self.root / data_t.format(chunk_index=int(r["data/chunk_index"]),
                                                     file_index=int(r["data/file_index"]))
                    video = {}
                    for k in self.video_keys:
                        vp = self.root / video_t.format(video_key=k, chunk_index=int(r[f"videos/{k}/chunk_index"]),
                                                        file_index=int(r[f"videos/{k}/file_index"]))
                        video[k] = (vp, float(r[f"videos/{k}/from_timestamp"]))
                except KeyError as e:
                    raise DatasetError(f"dataset {self.root}: episode {i} in {f.relative_to(self.root)} lacks "
                                       f"column {e.args[0]!r}; the v3.0 episode table is incomplete") from e
                tasks = r.get("tasks") or ()
                eps.append(Episode(i, int(r["length"]), tuple(tasks), data, video))
        eps.sort(key=lambda e: e.index)
        return eps

    # --------------------------------------------------------------------------------- accessors
    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return sum(e.length for e in self.episodes)

    def episode(self, ep: int) -> Episode:
        if ep not in self._by_index:
            raise DatasetError(f"dataset {self.root}: no episode {ep} (it has {self.num_episodes} episodes)")
        return self.episodes[self._by_index[ep]]

    def feature_dim(self, key: str) -> int:
        shape = self.features[key].get("shape", [1])
        return int(np.prod(shape)) if shape else 1

    def resolve_key(self, name: str) -> tuple[str, slice | None]:
        """Feature name or GR00T modality sub-key ("state.left_arm", "action.gripper", "video.ego_view")
        -> (parquet/video column, slice of its last axis or None)."""
        if name in self.features:
            return name, None
        head, _, sub = name.partition(".")
        group = self.modality.get(head, {})
        if sub and sub in group:
            ent = group[sub]
            default = {"state": "observation.state", "action": "action"}.get(head, name)
            col = ent.get("original_key", default if head in ("state", "action") else name)
            if "start" in ent:
                return col, slice(int(ent["start"]), int(ent["end"]))
            return col, None
        have = sorted(self.features) + [f"{g}.{s}" for g, v in self.modality.items() for s in v]
        raise DatasetError(f"dataset {self.root}: key {name!r} is neither a feature in meta/info.json nor a "
                           f"meta/modality.json sub-key; available: {have}. Fix the embodiment spec's keys.")

    def video_key_for(self, preferred: str | None) -> str:
        """The camera to read: ``preferred`` if the dataset has it (or a modality alias of it), else the only
        camera; several cameras and no match is an error naming them."""
        if preferred:
            try:
                col, _ = self.resolve_key(preferred)
                if col in self.video_keys:
                    return col
            except DatasetError:
                pass
        if len(self.video_keys) == 1:
            return self.video_keys[0]
        raise DatasetError(f"dataset {self.root}: cannot choose a camera (wanted {preferred!r}, has "
                           f"{self.video_keys}); set data.video_key or the embodiment spec's video_key")

    def task_of(self, task_index: int) -> str:
        if task_index not in self.tasks:
            raise DatasetError(f"dataset {self.root}: task_index {task_index} not in the tasks table "
                               f"(meta/tasks.*); it has {sorted(self.tasks)}")
        return self.tasks[task_index]

    # ---------------------------------------------------------------------------------- low-dim data
    def episode_columns(self, ep: int, keys=None) -> dict[str, np.ndarray]:
        """All (or ``keys``) non-video columns of episode ``ep``: (length,) or (length, dim) numpy arrays."""
        with self._lock:
            cols = self._cache.get(ep)
            if cols is not None:
                self._cache.move_to_end(ep)
        if cols is None:
            cols = self._load_columns(ep)
            with self._lock:
                self._cache[ep] = cols
                while len(self._cache) > self._cache_size:
                    self._cache.popitem(last=False)
        if keys is None:
            return cols
        out = {}
        for k in keys:
            col, sl = self.resolve_key(k)
            if col not in cols:
                e = self.episode(ep)
                raise DatasetError(f"dataset {self.root}: episode {ep} file {e.data_file.relative_to(self.root)} "
                                   f"has no column {col!r} (columns: {sorted(cols)}); fix the embodiment spec or "
                                   "the dataset")
            out[k] = cols[col] if sl is None else cols[col][:, sl]
        return out

    def _load_columns(self, ep: int) -> dict[str, np.ndarray]:
        e = self.episode(ep)
        rel = e.data_file.relative_to(self.root) if e.data_file.is_relative_to(self.root) else e.data_file
        if not e.data_file.is_file():
            raise DatasetError(f"dataset {self.root}: episode {ep}: data file {rel} does not exist; the dataset "
                               "is incomplete (re-copy it or drop the episode from meta/episodes)")
        table = self._read_data_file(e.data_file, ep, rel)
        if self.version == "v3.0":
            if "episode_index" not in table.column_names:
                raise DatasetError(f"dataset {self.root}: data file {rel} lacks the episode_index column")
            mask = pc.equal(table.column("episode_index"), ep)
            table = table.filter(mask)
        cols = {}
        for name in table.column_names:
            if self.features.get(name, {}).get("dtype") in ("video", "image"):
                continue
            arr = _column_to_numpy(table.column(name))
            if name in self.features and name not in INDEX_COLUMNS:
                dim = self.feature_dim(name)
                got = arr.shape[1] if arr.ndim == 2 else 1
                if got != dim:
                    raise DatasetError(
                        f"dataset {self.root}: episode {ep}: column {name!r} in {rel} has {got} dims but "
                        f"meta/info.json says shape {self.features[name].get('shape')}; fix info.json or "
                        "rewrite the episode")
                if arr.ndim == 1 and self.features[name].get("shape") not in ([1], (1,), [], None):
                    arr = arr[:, None]
            cols[name] = arr
        n = table.num_rows
        if n != e.length:
            raise DatasetError(f"dataset {self.root}: episode {ep}: {rel} has {n} rows but meta/episodes says "
                               f"length {e.length}; rewrite meta/episodes or the data file")
        if "frame_index" in cols and n and not np.array_equal(cols["frame_index"], np.arange(n)):
            raise DatasetError(f"dataset {self.root}: episode {ep}: frame_index in {rel} is not 0..{n - 1} "
                               "(rows missing or out of order)")
        if "timestamp" in cols and "frame_index" in cols and n:
            # frames are addressed by index (t = i / fps); a dataset whose timestamps drift from that
            # (dropped frames, variable rate) would silently pair the wrong frames with the actions
            off = np.abs(cols["timestamp"].astype(np.float64).reshape(n) - cols["frame_index"] / self.fps)
            if off.max() > 0.5 / self.fps:
                k = int(off.argmax())
                raise DatasetError(f"dataset {self.root}: episode {ep}: {rel} row {k} has timestamp "
                                   f"{float(cols['timestamp'].reshape(n)[k]):.4f}s but frame_index/fps = "
                                   f"{cols['frame_index'][k] / self.fps:.4f}s; the episode is not at a constant "
                                   f"{self.fps} fps: resample it")
        missing = [k for k, v in self.features.items()
                   if v.get("dtype") not in ("video", "image") and k not in cols]
        if missing:
            raise DatasetError(f"dataset {self.root}: episode {ep}: {rel} lacks columns {missing} that "
                               "meta/info.json lists as features")
        return cols

    def _read_data_file(self, path: Path, ep: int, rel) -> pa.Table:
        """Whole parquet file; v3.0 files hold many episodes, so the last two are kept (per process)."""
        with self._lock:
            t = self._files.get(path)
        if t is not None:
            return t
        try:
            t = pq.read_table(path)
        except (pa.ArrowInvalid, OSError) as err:
            raise DatasetError(f"dataset {self.root}: episode {ep}: data file {rel} is not a readable parquet "
                               f"file ({err})") from err
        if self.version == "v3.0":
            with self._lock:
                self._files[path] = t
                while len(self._files) > 2:
                    self._files.popitem(last=False)
        return t

    # -------------------------------------------------------------------------------------- video
    def check_video(self, ep: int, key: str) -> None:
        """Header check (once per episode/camera): file exists, opens, and holds the episode's frames."""
        if (ep, key) in self._checked_video:
            return
        e = self.episode(ep)
        if key not in e.video:
            raise DatasetError(f"dataset {self.root}: episode {ep} has no video {key!r}; videos: "
                               f"{sorted(e.video)}")
        path, from_ts = e.video[key]
        try:
            info = probe_video(path)
        except VideoError as err:
            raise DatasetError(f"dataset {self.root}: episode {ep}, camera {key}: {err}") from err
        if self.version.startswith("v2") and info["frames"] and info["frames"] != e.length:
            raise DatasetError(
                f"dataset {self.root}: episode {ep}: video {path.relative_to(self.root)} has {info['frames']} "
                f"frames but the parquet/meta length is {e.length}; re-encode the video or fix the episode")
        if self.version == "v3.0" and info["duration_s"]:
            end = from_ts + e.length / self.fps
            if end > info["duration_s"] + 1.5 / self.fps:
                raise DatasetError(
                    f"dataset {self.root}: episode {ep}: video {path.relative_to(self.root)} lasts "
                    f"{info['duration_s']:.3f}s but the episode needs frames up to {end:.3f}s; the video is "
                    "truncated or meta/episodes is wrong")
        self._checked_video.add((ep, key))

    def read_frames(self, ep: int, key: str, indices, size: int | None = None) -> np.ndarray:
        """Frames ``indices`` (within the episode) of camera ``key`` -> uint8 (n, H, W, 3)."""
        self.check_video(ep, key)
        e = self.episode(ep)
        path, from_ts = e.video[key]
        idx = np.asarray(indices)
        if idx.size and (idx.min() < 0 or idx.max() >= e.length):
            raise DatasetError(f"dataset {self.root}: episode {ep}: frame indices {idx.tolist()} outside "
                               f"0..{e.length - 1}")
        try:
            return self._video.read(path, idx, self.fps, from_ts=from_ts, size=size)
        except VideoError as err:
            raise DatasetError(f"dataset {self.root}: episode {ep}, camera {key}: {err}") from err

    def validate(self) -> None:
        """Touch every episode's parquet and video headers (used by compute_stats and tests)."""
        for e in self.episodes:
            self._load_columns(e.index)
            for k in self.video_keys:
                self.check_video(e.index, k)


def __getattr__(name: str):
    # The writer lives in lerobot_writer.py (which imports this module); re-exported lazily so that
    # `from wam_jax.data.lerobot import LeRobotWriter` works without an import cycle.
    if name == "LeRobotWriter":
        from wam_jax.data.lerobot_writer import LeRobotWriter

        return LeRobotWriter
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
