"""Normalisation statistics of a LeRobot dataset (parquet columns only, one streaming pass).

    python -m experiments.compute_stats DATASET [--embodiment NAME] [--out FILE]

Writes ``DATASET/meta/wam_stats.json`` by default (the loader uses it while the dataset's frame count is
unchanged); the same JSON layout is stored as ``norm_stats.json`` in every checkpoint.
"""

from __future__ import annotations

import argparse
import time

from wam_jax.data.stats import main_compute_stats


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("dataset", help="LeRobot dataset root (folder with meta/info.json)")
    p.add_argument("--embodiment", default="", help="embodiment tag (default: meta/info.json 'embodiment')")
    p.add_argument("--out", default="", help="output JSON (default: DATASET/meta/wam_stats.json)")
    a = p.parse_args(argv)
    t0 = time.time()
    out, stats, warnings = main_compute_stats(a.dataset, embodiment=a.embodiment or None, out=a.out or None)
    for w in warnings:
        print("warning:", w)
    for k, s in stats.items():
        print(f"{k:28s} dims={len(s.min):3d} count={s.count} min[0]={s.min[0]:+.4f} max[0]={s.max[0]:+.4f}")
    print(f"wrote {out} in {time.time() - t0:.2f}s")


if __name__ == "__main__":
    main()
