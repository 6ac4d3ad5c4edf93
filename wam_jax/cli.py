"""Command-line config resolution shared by every entry point.

``--config NAME`` picks a preset from :data:`wam_jax.configs.PRESETS` (default given by the caller);
every other flag overrides a field of the resolved :class:`~wam_jax.configs.Config` through tyro, so
``--help`` lists every field with its preset value. The resolved config is printed before running.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any, TypeVar

import tyro

from wam_jax import configs

T = TypeVar("T")


def split_preset(argv: Sequence[str], default: str) -> tuple[str, list[str]]:
    """Pull ``--config NAME`` / ``--config=NAME`` out of argv; return (name, remaining args)."""
    args = list(argv)
    name = default
    out: list[str] = []
    i = 0
    while i < len(args):
        a = args[i]
        if a == "--config":
            if i + 1 >= len(args):
                raise SystemExit(f"--config needs a preset name: one of {sorted(configs.PRESETS)}")
            name = args[i + 1]
            i += 2
            continue
        if a.startswith("--config="):
            name = a.split("=", 1)[1]
            i += 1
            continue
        out.append(a)
        i += 1
    if name not in configs.PRESETS:
        raise SystemExit(f"unknown --config {name!r}; choose one of {sorted(configs.PRESETS)}")
    return name, out


def parse_config(
    argv: Sequence[str] | None = None,
    *,
    default_preset: str = "tiny",
    description: str = "",
    print_config: bool = True,
) -> configs.Config:
    """Resolve a :class:`Config` from the command line (preset + tyro overrides) and print it."""
    argv = sys.argv[1:] if argv is None else list(argv)
    name, rest = split_preset(argv, default_preset)
    preset = configs.get_config(name)
    desc = (description + "\n\n" if description else "") + (
        f"Preset: --config NAME, one of {sorted(configs.PRESETS)} (default {default_preset!r}); "
        "flags below override its fields."
    )
    cfg = tyro.cli(configs.Config, default=preset, args=rest, description=desc)
    if print_config:
        print(f"# resolved config (preset {name!r})")
        print(configs.to_json(cfg), flush=True)
    return cfg


def parse_with_extra(
    extra_cls: type[T],
    argv: Sequence[str] | None = None,
    *,
    default_preset: str = "tiny",
    description: str = "",
    print_config: bool = True,
) -> tuple[configs.Config, T]:
    """Like :func:`parse_config` but also parses a script-specific dataclass under ``--run.*``."""
    argv = sys.argv[1:] if argv is None else list(argv)
    name, rest = split_preset(argv, default_preset)
    preset = configs.get_config(name)

    import dataclasses

    # make_dataclass keeps real type objects (a class body would turn them into unresolvable strings
    # under `from __future__ import annotations`).
    _Args = dataclasses.make_dataclass("_Args", [("cfg", configs.Config), ("run", extra_cls)], frozen=True)

    default: Any = _Args(cfg=preset, run=extra_cls())
    desc = (description + "\n\n" if description else "") + (
        f"Preset: --config NAME, one of {sorted(configs.PRESETS)} (default {default_preset!r})."
    )
    parsed = tyro.cli(_Args, default=default, args=rest, description=desc)
    if print_config:
        print(f"# resolved config (preset {name!r})")
        print(configs.to_json(parsed.cfg), flush=True)
    return parsed.cfg, parsed.run
