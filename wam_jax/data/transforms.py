"""Embodiment specs and the transforms between raw LeRobot columns and the model's padded layout.

An :class:`EmbodimentSpec` lists, for state and for actions, the raw parts (column, slice, normalisation)
in model order. Each part becomes ``end - start`` dims (``2 * (end - start)`` for ``sincos``); the parts are
concatenated and right-padded with zeros to ``state_dim`` (64) / ``action_dim`` (66), with a boolean mask
marking the real dims. Normalisations (per dim, from :mod:`wam_jax.data.stats`):

* ``min_max``: ``2 (x - min) / (max - min) - 1`` -> [-1, 1]; dims with max == min map to 0.
* ``q01_q99``: the same with q01 / q99 as the range (values outside are not clipped).
* ``sincos``: ``[sin(x), cos(x)]`` (angles; no statistics needed).
* ``none``: passed through.

The same spec object is used by the data pipeline, the simulator and the policy, so training and
serving cannot drift. ``embodiment_id`` is ``spec.slot``.
"""

from __future__ import annotations

import importlib
import importlib.util
from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

Norm = Literal["min_max", "q01_q99", "sincos", "none"]
NORMS = ("min_max", "q01_q99", "sincos", "none")
STATE_DIM = 64
ACTION_DIM = 66


@dataclass(frozen=True)
class Part:
    """A slice ``[start, end)`` of raw column ``key`` with one normalisation.

    ``key`` may be a LeRobot feature ("observation.state") or a GR00T modality sub-key ("state.left_arm");
    the slice is applied after resolving it. ``relative`` marks action parts that are deltas: near episode
    ends they are zero-padded instead of repeating the last value.
    """

    key: str
    start: int
    end: int
    norm: Norm = "min_max"
    name: str = ""
    relative: bool = False

    def __post_init__(self):
        if self.norm not in NORMS:
            raise ValueError(f"part {self.name or self.key}: norm {self.norm!r} not in {NORMS}")
        if not 0 <= self.start < self.end:
            raise ValueError(f"part {self.name or self.key}: bad slice [{self.start}, {self.end})")

    @property
    def raw_dim(self) -> int:
        return self.end - self.start

    @property
    def out_dim(self) -> int:
        return self.raw_dim * (2 if self.norm == "sincos" else 1)


@dataclass(frozen=True)
class EmbodimentSpec:
    """How one embodiment's raw columns map to the padded 64-d state and 66-d action."""

    name: str
    slot: int
    state: tuple[Part, ...]
    action: tuple[Part, ...]
    video_key: str = "observation.images.ego"
    state_dim: int = STATE_DIM
    action_dim: int = ACTION_DIM
    description: str = ""

    def __post_init__(self):
        for what, parts, cap in (("state", self.state, self.state_dim), ("action", self.action, self.action_dim)):
            n = sum(p.out_dim for p in parts)
            if n > cap:
                raise ValueError(f"embodiment {self.name}: {what} parts give {n} dims > {what}_dim {cap}")

    # ------------------------------------------------------------------------------------- layout
    @property
    def state_keys(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(p.key for p in self.state))

    @property
    def action_keys(self) -> tuple[str, ...]:
        return tuple(dict.fromkeys(p.key for p in self.action))

    @property
    def state_out_dim(self) -> int:
        return sum(p.out_dim for p in self.state)

    @property
    def action_out_dim(self) -> int:
        return sum(p.out_dim for p in self.action)

    @property
    def raw_action_dim(self) -> int:
        return sum(p.raw_dim for p in self.action)

    @property
    def raw_state_dim(self) -> int:
        return sum(p.raw_dim for p in self.state)

    def state_mask(self) -> np.ndarray:
        m = np.zeros(self.state_dim, bool)
        m[: self.state_out_dim] = True
        return m

    def action_mask(self, horizon: int) -> np.ndarray:
        m = np.zeros((horizon, self.action_dim), bool)
        m[:, : self.action_out_dim] = True
        return m

    def with_normalization(self, mode: str) -> EmbodimentSpec:
        """Same spec with every min_max / q01_q99 part switched to ``mode`` (DataConfig.normalization)."""
        if mode not in ("min_max", "q01_q99"):
            raise ValueError(f"normalization must be 'min_max' or 'q01_q99', got {mode!r}")

        def sw(parts):
            return tuple(replace(p, norm=mode) if p.norm in ("min_max", "q01_q99") else p for p in parts)

        return replace(self, state=sw(self.state), action=sw(self.action))

    # -------------------------------------------------------------------------------- transforms
    def normalize_state(self, columns: dict[str, np.ndarray], stats: dict) -> tuple[np.ndarray, np.ndarray]:
        """``columns[key]`` (..., raw) -> (state (..., state_dim) f32, mask (state_dim,) bool)."""
        return _forward(self.state, columns, stats, self.state_dim, self.name, "state"), self.state_mask()

    def state_normalizer(self, stats: dict):
        """:meth:`normalize_state`'s state with ``stats`` read once: -> ``fn(columns) -> (..., state_dim)
        f32`` (the same numbers; for a server, which normalises one request at a time)."""
        return compile_forward(self.state, stats, self.state_dim, self.name, "state")

    def action_normalizer(self, stats: dict):
        """:meth:`normalize_actions`'s actions with ``stats`` read once: -> ``fn(columns) -> (..., H,
        action_dim) f32`` (the same numbers; for the data loader, which normalises sample after sample)."""
        return compile_forward(self.action, stats, self.action_dim, self.name, "action")

    def normalize_actions(self, columns: dict[str, np.ndarray], stats: dict) -> tuple[np.ndarray, np.ndarray]:
        """``columns[key]`` (..., H, raw) -> (actions (..., H, action_dim) f32, mask (H, action_dim) bool)."""
        out = _forward(self.action, columns, stats, self.action_dim, self.name, "action")
        return out, self.action_mask(out.shape[-2] if out.ndim >= 2 else 1)

    def unnormalize_actions(self, actions: np.ndarray, stats: dict) -> np.ndarray:
        """Normalised (..., action_dim) -> raw actions (..., raw_action_dim), parts concatenated in order
        (sincos parts back to angles with atan2). For ``g1_sim`` that is the 66-d sim action."""
        return _inverse(self.action, np.asarray(actions, np.float32), stats, self.name)

    def unnormalize_state(self, state: np.ndarray, stats: dict) -> np.ndarray:
        return _inverse(self.state, np.asarray(state, np.float32), stats, self.name)


def _key_stats(stats: dict, key: str, part: Part, spec_name: str, what: str):
    if key not in stats:
        raise KeyError(f"embodiment {spec_name}: no norm stats for {what} key {key!r} (have {sorted(stats)}); "
                       "compute them with `python -m experiments.compute_stats DATASET`")
    s = stats[key]
    get = (lambda n: np.asarray(s[n], np.float64)) if isinstance(s, dict) else (lambda n: np.asarray(getattr(s, n)))
    lo, hi = ("min", "max") if part.norm == "min_max" else ("q01", "q99")
    return get(lo).reshape(-1)[part.start:part.end], get(hi).reshape(-1)[part.start:part.end]


def _forward(parts, columns, stats, dim, spec_name, what) -> np.ndarray:
    return compile_forward(parts, stats, dim, spec_name, what)(columns)


def compile_forward(parts, stats, dim, spec_name, what):
    """The normalisation of ``parts`` with its stats read once: -> ``fn(columns) -> (..., dim) f32``.

    What ``normalize_state`` / ``normalize_actions`` run; a server keeps the returned fn, so a request
    does not parse the stats again (``Policy.state_fn``). Adjacent affine parts of one column run as one
    segment and each column is converted once: elementwise, so the same numbers as part by part."""
    needs: dict[str, Part] = {}  # column -> the part reaching furthest into it (the shape check)
    segments: list[list] = []  # [key, start, end, norm, lo, safe_rng, ok]; affine norms carry stats
    for p in parts:
        if p.key not in needs or p.end > needs[p.key].end:
            needs[p.key] = p
        if p.norm in ("sincos", "none"):
            lo = safe = ok = None
        else:
            lo, hi = _key_stats(stats, p.key, p, spec_name, what)
            rng = hi - lo
            ok = rng > 1e-8  # a constant dim maps to 0
            safe = np.where(ok, rng, 1.0)
        prev = segments[-1] if segments else None
        if (prev is not None and prev[0] == p.key and prev[2] == p.start and prev[3] == p.norm
                and p.norm != "sincos"):  # sincos stays per part: its output is [sin(x), cos(x)]
            prev[2] = p.end
            if lo is not None:
                prev[4:7] = [np.concatenate([prev[4], lo]), np.concatenate([prev[5], safe]),
                             np.concatenate([prev[6], ok])]
        else:
            segments.append([p.key, p.start, p.end, p.norm, lo, safe, ok])

    def fn(columns) -> np.ndarray:
        xs = {}
        for key, p in needs.items():
            if key not in columns:
                raise KeyError(f"embodiment {spec_name}: {what} column {key!r} missing (got {sorted(columns)})")
            x = np.asarray(columns[key], np.float64)
            if x.shape[-1] < p.end:
                raise ValueError(f"embodiment {spec_name}: {what} column {key!r} has {x.shape[-1]} dims, part "
                                 f"{p.name or key} needs [{p.start}, {p.end}); the dataset does not match the spec")
            xs[key] = x
        pieces = []
        for key, start, stop, norm, lo, safe_rng, ok in segments:
            x = xs[key][..., start:stop]
            if norm == "sincos":
                pieces.append(np.concatenate([np.sin(x), np.cos(x)], -1))
            elif norm == "none":
                pieces.append(x)
            else:
                pieces.append(np.where(ok, 2.0 * (x - lo) / safe_rng - 1.0, 0.0))
        if not pieces:
            return np.zeros((dim,), np.float32)
        cat = np.concatenate(pieces, -1)
        out = np.zeros((*cat.shape[:-1], dim), np.float32)
        out[..., : cat.shape[-1]] = cat
        return out

    return fn


def _inverse(parts, y: np.ndarray, stats, spec_name) -> np.ndarray:
    outs, off = [], 0
    for p in parts:
        seg = y[..., off:off + p.out_dim].astype(np.float64)
        off += p.out_dim
        if p.norm == "sincos":
            n = p.raw_dim
            x = np.arctan2(seg[..., :n], seg[..., n:])
        elif p.norm == "none":
            x = seg
        else:
            lo, hi = _key_stats(stats, p.key, p, spec_name, "action")
            x = (seg + 1.0) * 0.5 * (hi - lo) + lo
        outs.append(x)
    return np.concatenate(outs, -1).astype(np.float32)


# ------------------------------------------------------------------------------------------ images
def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """uint8 (..., H, W, 3) -> uint8 (..., size, size, 3): centre crop to square, then area resize.

    The same function the data pipeline applies while decoding (see ``video._to_rgb``), for images that
    arrive as arrays (policy inputs)."""
    import av

    frames = np.asarray(frames)
    if frames.dtype != np.uint8 or frames.shape[-1] != 3:
        raise ValueError(f"images must be uint8 (..., H, W, 3), got {frames.dtype} {frames.shape}")
    lead = frames.shape[:-3]
    flat = frames.reshape((-1, *frames.shape[-3:]))
    h, w = flat.shape[1:3]
    m = min(h, w)
    y0, x0 = (h - m) // 2, (w - m) // 2
    flat = flat[:, y0:y0 + m, x0:x0 + m]
    if m == size:
        return np.ascontiguousarray(flat).reshape((*lead, size, size, 3))
    out = np.stack([av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")
                    .reformat(width=size, height=size, format="rgb24", interpolation="AREA").to_ndarray()
                    for f in flat])
    return out.reshape((*lead, size, size, 3))


def to_model_range(frames: np.ndarray) -> np.ndarray:
    """uint8 -> float32 in [-1, 1] (what the VAE expects)."""
    return np.asarray(frames, np.float32) / 127.5 - 1.0


def spec_from_parts(*, name: str, slot: int, state_column: str, action_column: str, state_parts, action_parts,
                    state_dim: int = STATE_DIM, action_dim: int = ACTION_DIM,
                    video_key: str = "observation.images.ego", description: str = "") -> EmbodimentSpec:
    """Build a spec from plain tables ``(part_name, (raw_start, raw_end), norm, (model_start, model_end))``
    (the form envs/g1_spec.py uses, free of wam_jax types). The model slices must tile the layout in
    order; a gap or overlap is an error naming the part."""

    def conv(column, rows, what):
        parts, off = [], 0
        for pname, (a, b), norm, (ma, mb) in rows:
            p = Part(column, int(a), int(b), norm, pname)
            if (ma, mb) != (off, off + p.out_dim):
                raise ValueError(f"embodiment {name}: {what} part {pname!r} declares model slice [{ma}, {mb}) but "
                                 f"follows on [{off}, {off + p.out_dim}) ({norm} of {p.raw_dim} raw dims)")
            off += p.out_dim
            parts.append(p)
        return tuple(parts)

    return EmbodimentSpec(name=name, slot=slot, state=conv(state_column, state_parts, "state"),
                          action=conv(action_column, action_parts, "action"), video_key=video_key,
                          state_dim=state_dim, action_dim=action_dim, description=description)


# ---------------------------------------------------------------------------------------- registry
_REGISTRY: dict[str, EmbodimentSpec] = {}
_PROVISIONAL: set[str] = set()
_LAZY_MODULES = ("envs.g1_spec",)  # modules that define specs; imported on first lookup (no mujoco)
_lazy_done = False


def register_embodiment(spec: EmbodimentSpec, *, provisional: bool = False) -> EmbodimentSpec:
    """Add ``spec``. A name or slot already taken is an error, except that a provisional spec (our
    built-in stand-ins) is replaced by a real one of the same name."""
    old = _REGISTRY.get(spec.name)
    if old is not None and spec.name not in _PROVISIONAL and old != spec:
        raise ValueError(f"embodiment {spec.name!r} is already registered")
    for other in _REGISTRY.values():
        if other.slot == spec.slot and other.name != spec.name:
            raise ValueError(f"embodiment {spec.name!r}: slot {spec.slot} already used by {other.name!r}")
    _REGISTRY[spec.name] = spec
    if provisional:
        _PROVISIONAL.add(spec.name)
    else:
        _PROVISIONAL.discard(spec.name)
    return spec


def _load_lazy() -> None:
    global _lazy_done
    if _lazy_done:
        return
    _lazy_done = True
    for mod in _LAZY_MODULES:
        try:
            found = importlib.util.find_spec(mod)
        except ModuleNotFoundError:
            found = None
        if found is None:
            continue
        m = importlib.import_module(mod)
        # A module may define register() (envs/g1_spec.py does), or EmbodimentSpec objects at top level.
        if callable(getattr(m, "register", None)):
            m.register()
        for v in vars(m).values():
            if isinstance(v, EmbodimentSpec) and _REGISTRY.get(v.name) is not v:
                register_embodiment(v)


class UnknownEmbodimentError(KeyError):
    def __str__(self) -> str:  # KeyError would repr() the message
        return str(self.args[0])


def get_embodiment(name: str) -> EmbodimentSpec:
    _load_lazy()
    if name not in _REGISTRY:
        raise UnknownEmbodimentError(f"unknown embodiment {name!r}; registered: {sorted(_REGISTRY)}. Register it with "
                       "wam_jax.data.transforms.register_embodiment(EmbodimentSpec(...)) or set "
                       '"embodiment" in the dataset\'s meta/info.json')
    return _REGISTRY[name]


def list_embodiments() -> list[str]:
    _load_lazy()
    return sorted(_REGISTRY, key=lambda n: _REGISTRY[n].slot)


def is_provisional(name: str) -> bool:
    _load_lazy()
    return name in _PROVISIONAL


# Provisional G1 spec, exactly TEAM.md's sim column layout; envs/g1_spec.py (SIM) replaces it when present.
# observation.state (35 raw): 29 joint angles -> sin/cos (58), 2 grippers min-max, 3 gravity none,
# 1 pelvis height min-max = 64. action (66): 64 motion-token values (none) + 2 grippers min-max.
G1_SIM_PROVISIONAL = EmbodimentSpec(
    name="g1_sim", slot=0,
    state=(Part("observation.state", 0, 29, "sincos", "joint_pos"),
           Part("observation.state", 29, 31, "min_max", "gripper"),
           Part("observation.state", 31, 34, "none", "gravity"),
           Part("observation.state", 34, 35, "min_max", "height")),
    action=(Part("action", 0, 64, "none", "motion_token"),
            Part("action", 64, 66, "min_max", "gripper")),
    video_key="observation.images.ego",
    description="simulated Unitree G1 (provisional until envs/g1_spec.py exists)",
)
# A second synthetic embodiment with a short joint-space action (7 arm joints + 1 gripper), so the
# stage-2 mixture exercises per-embodiment projectors and masks.
ARM7_SIM = EmbodimentSpec(
    name="arm7_sim", slot=1,
    state=(Part("observation.state", 0, 7, "sincos", "joint_pos"),
           Part("observation.state", 7, 8, "min_max", "gripper")),
    action=(Part("action", 0, 7, "min_max", "joint_target"),
            Part("action", 7, 8, "min_max", "gripper")),
    video_key="observation.images.ego",
    description="synthetic 7-DoF arm with a gripper (default stage-2 data)",
)
register_embodiment(G1_SIM_PROVISIONAL, provisional=True)
register_embodiment(ARM7_SIM)
