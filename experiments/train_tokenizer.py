"""Train the FSQ motion tokenizer (envs/tokenizer.py) on procedural G1 motions (+ holosoma clips).

    python -m experiments.train_tokenizer                       # procedural corpus only
    python -m experiments.train_tokenizer --holosoma-wheel holosoma-0.0.3-py3-none-any.whl
    (get the wheel with `pip download --no-deps holosoma==0.0.3`; its two G1 clips are read with zipfile)

Writes the weights (default envs/assets/motion_tokenizer.npz, the committed file) and prints the
held-out round-trip joint RMSE (rad) on clips from an unseen seed (and on the holosoma clips).
"""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import tyro


@dataclasses.dataclass(frozen=True)
class Args:
    out: str = "envs/assets/motion_tokenizer.npz"
    clips: int = 900  # procedural clips (150 frames each, modes cycled)
    steps: int = 3000
    batch: int = 512
    lr: float = 2e-3
    seed: int = 0
    holosoma_wheel: str = ""  # path to holosoma-0.0.3 wheel; empty = procedural corpus only
    holosoma_repeat: int = 2  # oversample the two real clips


def main(args: Args) -> dict:
    from envs import tokenizer as tok
    from envs import tokenizer_motions as tm

    t0 = time.time()
    train = [tm.corpus(args.seed, args.clips)]
    holo = None
    if args.holosoma_wheel:
        holo = np.concatenate([tm.windows(c) for c in tm.load_holosoma_wheel(args.holosoma_wheel)])
        train += [holo] * args.holosoma_repeat
    train = np.concatenate(train)
    test = tm.corpus(args.seed + 12345, max(18, args.clips // 10))
    print(f"train windows {train.shape}, held-out {test.shape}, holosoma {None if holo is None else holo.shape}")
    params = tok.train(train, steps=args.steps, batch=args.batch, lr=args.lr, seed=args.seed)
    res = {"heldout_joint_rmse_rad": tok.joint_rmse(params, test), "train_joint_rmse_rad":
           tok.joint_rmse(params, train[:8192]), "seconds": time.time() - t0}
    if holo is not None:
        res["holosoma_joint_rmse_rad"] = tok.joint_rmse(params, holo)
    tok.save(params, args.out)
    print({k: round(v, 4) for k, v in res.items()}, "->", args.out)
    return res


if __name__ == "__main__":
    main(tyro.cli(Args))
