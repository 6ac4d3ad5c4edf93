"""Parameter-count summary of the composed model (``jax.eval_shape``: no weights are materialised).

    python -m experiments.summary --config cosmos2b
"""

from __future__ import annotations

import sys


def format_table(name: str, counts: dict, num_embodiments: int) -> str:
    m = counts["motion"]
    e = num_embodiments
    rows = [
        ("Motion DiT trunk (16 blocks + time MLP + final AdaLN + 768->2560)", m["trunk"]),
        ("  position table (1024 x 768)", m["position_table"]),
        ("  state encoder, per embodiment slot", m["state_encoder_per_slot"]),
        ("  action encoder, per embodiment slot", m["action_encoder_per_slot"]),
        ("  decoder, per embodiment slot", m["decoder_per_slot"]),
        ("Motion DiT, one embodiment slot (DiT4DiT head)", m["total_one_slot"]),
        (f"  state encoder, all {e} slots", m["state_encoder_all_slots"]),
        (f"  action encoder, all {e} slots", m["action_encoder_all_slots"]),
        (f"  decoder, all {e} slots", m["decoder_all_slots"]),
        (f"Motion DiT, all {e} slots", m["total"]),
        ("Video DiT (incl. text projection)", counts["video"]),
        ("  of which crossattn_proj (100352 -> 1024)", counts["video_crossattn_proj"]),
        ("Text encoder (in-model; cached Reason1 embeddings = 0)", counts["text"]),
        ("Wan VAE (frozen)", counts["vae"]),
        ("Trainable, one embodiment slot", counts["trainable_one_slot"]),
        (f"Trainable, all {e} slots (paper: 2.5B)", counts["trainable"]),
    ]
    w = max(len(r[0]) for r in rows)
    lines = [f"parameter counts, config {name!r}", f"{'module':<{w}}  {'params':>15}  {'millions':>10}"]
    lines += [f"{label:<{w}}  {n:>15,}  {n / 1e6:>10.2f}" for label, n in rows]
    return "\n".join(lines)


def main(argv=None) -> None:
    from wam_jax import cli
    from wam_jax.models.wam import param_counts

    cfg = cli.parse_config(sys.argv[1:] if argv is None else argv, default_preset="cosmos2b",
                           description="Parameter counts of the composed MotionWAM model", print_config=False)
    print(format_table(cfg.name, param_counts(cfg.model), cfg.model.motion.num_embodiments))


if __name__ == "__main__":
    main()
