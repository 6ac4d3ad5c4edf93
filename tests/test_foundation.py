"""Foundation: presets resolve, configs round-trip, the CLI and the README's commands exist."""

from __future__ import annotations

import dataclasses
import re
import subprocess
import sys

import pytest

from wam_jax import cli, configs


@pytest.mark.parametrize("name", sorted(configs.PRESETS))
def test_presets_resolve_and_round_trip(name):
    cfg = configs.get_config(name)
    assert cfg.name == name
    back = configs.config_from_json(configs.to_json(cfg))
    assert back == cfg
    # Tuples survive the JSON trip as tuples (configs must stay hashable).
    hash(back)


def test_cosmos2b_matches_paper_table():
    cfg = configs.get_config("cosmos2b")
    v, m = cfg.model.video, cfg.model.motion
    assert (v.num_blocks, v.model_channels, v.num_heads, v.hook_block) == (28, 2048, 16, 17)
    assert (m.num_blocks, m.width, m.hidden_size, m.action_dim, m.state_dim, m.horizon) == (16, 768, 2560, 66, 64, 16)
    assert m.num_inference_steps == 4 and m.dropout == 0.2
    t = cfg.train
    assert (t.video_lr, t.motion_lr, t.min_lr, t.b2, t.weight_decay) == (1e-5, 1e-4, 5e-7, 0.95, 1e-8)
    assert [t.stage(i).steps for i in (1, 2, 3)] == [100_000, 50_000, 15_000]
    assert [t.stage(i).warmup_steps for i in (1, 2, 3)] == [5_000, 2_500, 750]
    assert [t.stage(i).repeated_diffusion_steps for i in (2, 3)] == [8, 4]
    assert [t.stage(i).num_devices for i in (1, 2, 3)] == [128, 32, 8]
    assert cfg.data.per_device_batch == 8
    assert cfg.model.wam.cond_frame_time == 1e-4 and cfg.model.wam.future_flow_steps == 1


def test_unknown_preset_and_keys_are_clear_errors():
    with pytest.raises(ValueError, match="unknown config preset 'nope'"):
        configs.get_config("nope")
    with pytest.raises(SystemExit, match="unknown --config"):
        cli.split_preset(["--config", "nope"], "tiny")
    bad = configs.to_dict(configs.get_config("tiny"))
    bad["model"]["video"]["not_a_field"] = 1
    with pytest.raises(ValueError, match="not_a_field"):
        configs.from_dict(configs.Config, bad)


def test_cli_overrides_fields(capsys):
    cfg = cli.parse_config(["--config", "cosmos2b", "--model.motion.num-blocks", "4", "--train.seed", "7"])
    assert cfg.name == "cosmos2b" and cfg.model.motion.num_blocks == 4 and cfg.train.seed == 7
    assert cfg.model.video.num_blocks == 28  # untouched fields keep the preset's value
    assert '"num_blocks": 4' in capsys.readouterr().out
    assert dataclasses.is_dataclass(cfg)


def test_stage1_help_lists_fields(repo_root):
    out = subprocess.run([sys.executable, "-m", "experiments.stage1", "--help"], capture_output=True,
                         text=True, cwd=repo_root, timeout=300)
    assert out.returncode == 0, out.stderr
    for flag in ("--model.video.num-blocks", "--train.stage1.steps", "--data.per-device-batch"):
        assert flag in out.stdout


def test_readme_commands_exist_in_makefile(repo_root):
    """Every `make X` the README names must be a real target (checked with make's dry run)."""
    readme = (repo_root / "README.md").read_text()
    targets = sorted(set(re.findall(r"\bmake ([a-z][a-z0-9-]*[a-z0-9])\b(?!-)", readme)))
    assert {"demo", "test"} <= set(targets)
    for t in targets:
        proc = subprocess.run(["make", "-n", t], capture_output=True, text=True, cwd=repo_root)
        assert proc.returncode == 0, f"README names `make {t}` but make -n fails: {proc.stderr}"


def test_ci_runs_make_test(repo_root):
    script = (repo_root / ".ci" / "run").read_text()
    assert "make test" in script and "set -e" in script


@dataclasses.dataclass(frozen=True)
class _ExtraArgs:
    episodes: int = 3
    name: str = "x"


def test_parse_with_extra_adds_run_flags():
    cfg, run = cli.parse_with_extra(_ExtraArgs, ["--config", "tiny", "--run.episodes", "5", "--cfg.train.seed", "3"],
                                    print_config=False)
    assert run == _ExtraArgs(episodes=5) and cfg.train.seed == 3 and cfg.name == "tiny"
