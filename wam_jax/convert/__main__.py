"""Convert PyTorch Cosmos-Predict2.5 DiT and Wan2.1 VAE weights to an orbax checkpoint.

  python -m wam_jax.convert --config cosmos2b --dit model_ema_bf16.pt --vae tokenizer.pth --out DIR

(config overrides such as --model.video.num-blocks 28 may follow.)

Either file may be omitted. Layouts (official Cosmos/Wan vs diffusers) are detected from the keys, or
forced with --dit-layout / --vae-layout. The conversion is strict: any missing, unexpected or
mis-shaped key aborts with the full list. Output: <out>/video, <out>/vae (orbax) + converted.json;
read back with ``wam_jax.convert.checkpoint_io.load_converted``.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    from wam_jax import cli
    from wam_jax.convert.checkpoint_io import save_converted
    from wam_jax.convert.common import load_state_dict
    from wam_jax.convert.cosmos_dit import convert_dit
    from wam_jax.convert.wan_vae import convert_vae

    ap = argparse.ArgumentParser(prog="python -m wam_jax.convert", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter, add_help=False)
    ap.add_argument("--out", default="", help="output directory (must not contain video/ or vae/ yet)")
    ap.add_argument("--dit", default="", help="DiT state dict (.pt/.pth/.safetensors), official or diffusers")
    ap.add_argument("--vae", default="", help="VAE state dict, official Wan2.1 or diffusers AutoencoderKLWan")
    ap.add_argument("--dit-layout", default="auto", choices=["auto", "official", "diffusers"])
    ap.add_argument("--vae-layout", default="auto", choices=["auto", "official", "diffusers"])
    argv = sys.argv[1:] if argv is None else list(argv)
    if "-h" in argv or "--help" in argv:
        ap.print_help()
        print("\nconfig flags (preset + overrides):")
    args, rest = ap.parse_known_args(argv)
    cfg = cli.parse_config(rest, default_preset="cosmos2b", description="model config for the conversion")
    if not args.out:
        raise SystemExit("--out DIR is required")
    if not (args.dit or args.vae):
        raise SystemExit("nothing to convert: pass --dit and/or --vae")
    parts, sources = {}, {}
    if args.dit:
        parts["video"] = convert_dit(load_state_dict(args.dit), cfg.model.video, args.dit_layout)
        sources["video"] = {"path": args.dit, "layout": args.dit_layout}
    if args.vae:
        parts["vae"] = convert_vae(load_state_dict(args.vae), cfg.model.vae, args.vae_layout)
        sources["vae"] = {"path": args.vae, "layout": args.vae_layout}
    out = save_converted(args.out, cfg, parts, sources)
    print(f"wrote {sorted(parts)} to {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
