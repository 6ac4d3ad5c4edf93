"""Write the embedded default datasets (procedural, LeRobot v2.1) used by `make demo` and the tiny preset.

    python -m experiments.make_default_data --out data/default [--size 64 --episodes 8 --length 64]
"""

from __future__ import annotations

import argparse
import time

from wam_jax.data.synthetic import write_default_datasets


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default="data/default", help="output folder (stage1/, stage2/, stage3/ inside)")
    p.add_argument("--size", type=int, default=64, help="square frame size in pixels")
    p.add_argument("--episodes", type=int, default=8, help="episodes per stage (stage 2: split over 2 embodiments)")
    p.add_argument("--length", type=int, default=64, help="frames per episode (stage 3: +16)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args(argv)
    t0 = time.time()
    roots = write_default_datasets(a.out, size=a.size, episodes=a.episodes, length=a.length, seed=a.seed)
    for name, root in roots.items():
        print(f"wrote {name:16s} -> {root}")
    print(f"done in {time.time() - t0:.1f}s")


if __name__ == "__main__":
    main()
