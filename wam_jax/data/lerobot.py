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
import shutil
import threading
from collections import OrderedDict
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from wam_jax.data.video import VideoError, VideoReader, encode_video, probe_video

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


# ============================================================================================ writer
class LeRobotWriter:
    """Write a LeRobot v2.1 (default) or v3.0 dataset, episode by episode.

    ``add_episode(videos={key: uint8 (T,H,W,3)}, columns={key: (T,) or (T,d)}, task="...")``; features
    are inferred from the first episode (float columns stored as float32 lists, ints as int64).
    ``finalize()`` writes meta/ (info, episodes, tasks, per-episode and global stats).
    """

    def __init__(self, root: str | Path, *, fps: float, version: str = "v2.1", robot_type: str | None = None,
                 embodiment: str | None = None, modality: dict | None = None, lossless: bool = False,
                 codec: str = "libx264", overwrite: bool = False, chunks_size: int = DEFAULT_CHUNKS_SIZE):
        if version not in ("v2.1", "v3.0"):
            raise ValueError(f"LeRobotWriter writes v2.1 or v3.0, not {version!r}")
        self.root = Path(root)
        if self.root.exists():
            if not overwrite:
                raise DatasetError(f"dataset {self.root}: already exists; pass overwrite=True or choose "
                                   "another path")
            shutil.rmtree(self.root)
        (self.root / "meta").mkdir(parents=True)
        self.fps, self.version, self.robot_type, self.embodiment = float(fps), version, robot_type, embodiment
        self.modality, self.lossless, self.codec, self.chunks_size = modality, lossless, codec, chunks_size
        self.features: dict[str, dict] | None = None
        self.tasks: dict[str, int] = {}
        self.episodes: list[dict] = []
        self.total_frames = 0
        self._v3_tables: list[pa.Table] = []
        self._v3_video: dict[str, list[np.ndarray]] = {}

    def _infer_features(self, videos, columns) -> dict[str, dict]:
        feats = {}
        for k, v in videos.items():
            t, h, w, c = v.shape
            feats[k] = {"dtype": "video", "shape": [h, w, c], "names": ["height", "width", "channels"],
                        "info": {"video.fps": self.fps, "video.height": h, "video.width": w, "video.channels": c,
                                 "video.codec": "h264", "video.pix_fmt": "rgb24" if self.lossless else "yuv420p",
                                 "video.is_depth_map": False, "has_audio": False}}
        for k, v in columns.items():
            v = np.asarray(v)
            dtype = "float32" if np.issubdtype(v.dtype, np.floating) else (
                "bool" if v.dtype == np.bool_ else "int64")
            feats[k] = {"dtype": dtype, "shape": [int(v.shape[1]) if v.ndim == 2 else 1], "names": None}
        for k, dt in (("timestamp", "float32"), ("frame_index", "int64"), ("episode_index", "int64"),
                      ("index", "int64"), ("task_index", "int64")):
            feats[k] = {"dtype": dt, "shape": [1], "names": None}
        return feats

    def add_episode(self, *, videos: dict[str, np.ndarray], columns: dict[str, np.ndarray], task: str) -> int:
        lengths = {k: len(v) for k, v in {**videos, **columns}.items()}
        if len(set(lengths.values())) != 1:
            raise DatasetError(f"dataset {self.root}: episode {len(self.episodes)} has inconsistent lengths "
                               f"{lengths}; every video and column needs one row per frame")
        n = next(iter(lengths.values()))
        if n == 0:
            raise DatasetError(f"dataset {self.root}: episode {len(self.episodes)} is empty")
        if self.features is None:
            self.features = self._infer_features(videos, columns)
        expected = {k for k, v in self.features.items() if k not in INDEX_COLUMNS}
        if set(videos) | set(columns) != expected:
            raise DatasetError(f"dataset {self.root}: episode {len(self.episodes)} keys "
                               f"{sorted(set(videos) | set(columns))} differ from the first episode's {sorted(expected)}")
        ep = len(self.episodes)
        tidx = self.tasks.setdefault(task, len(self.tasks))
        arrays, fields = [], []
        for k, v in columns.items():
            v = np.asarray(v)
            spec = self.features[k]
            if spec["dtype"] == "float32":
                v2 = v.astype(np.float32).reshape(n, -1)
                if v2.shape[1] != spec["shape"][0]:
                    raise DatasetError(f"dataset {self.root}: episode {ep} column {k!r} has {v2.shape[1]} dims, "
                                       f"first episode had {spec['shape'][0]}")
                arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(v2.reshape(-1)), v2.shape[1])
                              if self.version == "v3.0" else
                              pa.array(list(v2), type=pa.list_(pa.float32())))
            else:
                arrays.append(pa.array(v.reshape(n)))
            fields.append(k)
        base = self.total_frames
        for k, v in (("timestamp", (np.arange(n) / self.fps).astype(np.float32)),
                     ("frame_index", np.arange(n, dtype=np.int64)),
                     ("episode_index", np.full(n, ep, np.int64)),
                     ("index", np.arange(base, base + n, dtype=np.int64)),
                     ("task_index", np.full(n, tidx, np.int64))):
            arrays.append(pa.array(v))
            fields.append(k)
        table = pa.Table.from_arrays(arrays, names=fields)
        chunk = ep // self.chunks_size
        rec = {"episode_index": ep, "tasks": [task], "length": n,
               "stats": _episode_stats(columns, videos, n, self.fps)}
        if self.version == "v2.1":
            path = self.root / f"data/chunk-{chunk:03d}/episode_{ep:06d}.parquet"
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(table, path)
            for k, v in videos.items():
                encode_video(self.root / f"videos/chunk-{chunk:03d}/{k}/episode_{ep:06d}.mp4", v, self.fps,
                             lossless=self.lossless, codec=self.codec)
        else:
            self._v3_tables.append(table)
            for k, v in videos.items():
                self._v3_video.setdefault(k, []).append(np.asarray(v))
            rec["dataset_from_index"], rec["dataset_to_index"] = base, base + n
        self.episodes.append(rec)
        self.total_frames += n
        return ep

    def finalize(self) -> Path:
        if not self.episodes:
            raise DatasetError(f"dataset {self.root}: no episodes were added")
        info = {
            "codebase_version": self.version, "robot_type": self.robot_type,
            "total_episodes": len(self.episodes), "total_frames": self.total_frames,
            "total_tasks": len(self.tasks), "chunks_size": self.chunks_size, "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"}, "features": self.features,
        }
        if self.embodiment:
            info["embodiment"] = self.embodiment
        has_video = any(v["dtype"] == "video" for v in self.features.values())
        meta = self.root / "meta"
        if self.version == "v2.1":
            info.update(total_chunks=(len(self.episodes) - 1) // self.chunks_size + 1,
                        total_videos=len(self.episodes) * sum(v["dtype"] == "video" for v in self.features.values()),
                        data_path="data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet",
                        video_path="videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
                        if has_video else None)
            with open(meta / "episodes.jsonl", "w") as f:
                for e in self.episodes:
                    f.write(json.dumps({"episode_index": e["episode_index"], "tasks": e["tasks"],
                                        "length": e["length"]}) + "\n")
            with open(meta / "episodes_stats.jsonl", "w") as f:
                for e in self.episodes:
                    f.write(json.dumps({"episode_index": e["episode_index"], "stats": e["stats"]}) + "\n")
            with open(meta / "tasks.jsonl", "w") as f:
                for t, i in self.tasks.items():
                    f.write(json.dumps({"task_index": i, "task": t}) + "\n")
        else:
            self._finalize_v3(info, has_video)
        (meta / "info.json").write_text(json.dumps(info, indent=2))
        if self.modality is not None:
            (meta / "modality.json").write_text(json.dumps(self.modality, indent=2))
        (meta / "stats.json").write_text(json.dumps(_merge_episode_stats([e["stats"] for e in self.episodes])))
        return self.root

    def _finalize_v3(self, info: dict, has_video: bool) -> None:
        info.update(data_path="data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
                    video_path="videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
                    if has_video else None, data_files_size_in_mb=100, video_files_size_in_mb=500)
        data = self.root / "data/chunk-000/file-000.parquet"
        data.parent.mkdir(parents=True)
        pq.write_table(pa.concat_tables(self._v3_tables), data)
        rows = []
        for e in self.episodes:
            r = {"episode_index": e["episode_index"], "tasks": e["tasks"], "length": e["length"],
                 "data/chunk_index": 0, "data/file_index": 0,
                 "dataset_from_index": e["dataset_from_index"], "dataset_to_index": e["dataset_to_index"]}
            rows.append(r)
        for k, clips in self._v3_video.items():
            encode_video(self.root / f"videos/{k}/chunk-000/file-000.mp4", np.concatenate(clips), self.fps,
                         lossless=self.lossless, codec=self.codec)
            t0 = 0.0
            for r, clip in zip(rows, clips, strict=True):
                r[f"videos/{k}/chunk_index"], r[f"videos/{k}/file_index"] = 0, 0
                r[f"videos/{k}/from_timestamp"] = t0
                t0 += len(clip) / self.fps
                r[f"videos/{k}/to_timestamp"] = t0
        ep_file = self.root / "meta/episodes/chunk-000/file-000.parquet"
        ep_file.parent.mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), ep_file)
        tasks = sorted(self.tasks.items(), key=lambda kv: kv[1])
        table = pa.table({"task_index": pa.array([i for _, i in tasks], pa.int64()), "task": [t for t, _ in tasks]})
        # lerobot reads this with pandas and expects the task string as the DataFrame index
        pandas_meta = {"index_columns": ["task"], "column_indexes": [
            {"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
             "metadata": {"encoding": "UTF-8"}}], "columns": [
            {"name": "task_index", "field_name": "task_index", "pandas_type": "int64", "numpy_type": "int64",
             "metadata": None},
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None}],
            "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}}
        table = table.replace_schema_metadata({"pandas": json.dumps(pandas_meta)})
        pq.write_table(table, self.root / "meta/tasks.parquet")


def _episode_stats(columns: dict, videos: dict, n: int, fps: float) -> dict:
    """Per-episode min/max/mean/std/count (LeRobot's episodes_stats layout; images as (3,1,1) in [0,1])."""
    out = {}
    for k, v in columns.items():
        v = np.asarray(v, dtype=np.float64).reshape(n, -1)
        out[k] = {"min": v.min(0).tolist(), "max": v.max(0).tolist(), "mean": v.mean(0).tolist(),
                  "std": v.std(0).tolist(), "count": [n]}
    for k, v in videos.items():
        x = np.asarray(v[:: max(1, n // 16)], dtype=np.float64) / 255.0  # subsample frames like LeRobot
        per = x.reshape(-1, 3)
        out[k] = {s: np.asarray(f(per, 0)).reshape(3, 1, 1).tolist()
                  for s, f in (("min", np.min), ("max", np.max), ("mean", np.mean), ("std", np.std))}
        out[k]["count"] = [len(x)]
    return out


def _merge_episode_stats(stats: list[dict]) -> dict:
    """Global stats from per-episode ones (count-weighted mean and variance)."""
    out = {}
    for k in stats[0]:
        n = np.array([s[k]["count"][0] for s in stats], np.float64)
        mean = np.array([s[k]["mean"] for s in stats], np.float64)
        std = np.array([s[k]["std"] for s in stats], np.float64)
        w = (n / n.sum()).reshape((-1,) + (1,) * (mean.ndim - 1))
        m = (w * mean).sum(0)
        var = (w * (std**2 + (mean - m) ** 2)).sum(0)
        out[k] = {"min": np.min([s[k]["min"] for s in stats], 0).tolist(),
                  "max": np.max([s[k]["max"] for s in stats], 0).tolist(),
                  "mean": m.tolist(), "std": np.sqrt(var).tolist(), "count": [int(n.sum())]}
    return out
