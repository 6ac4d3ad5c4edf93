"""``python -m wam_jax.serving --checkpoint DIR`` (also ``make serve ARGS="--checkpoint DIR"``).

Loads the policy from a training checkpoint, compiles every device batch size, then serves the openpi
protocol on ``ws://HOST:PORT`` with ``GET /healthz`` on the same port. Binds 127.0.0.1 by default; pass
``--host 0.0.0.0`` to accept the robot's connections from the network.
"""

from __future__ import annotations

import dataclasses
import logging
import sys

import tyro


@dataclasses.dataclass(frozen=True)
class ServeArgs:
    """Serve a trained MotionWAM policy over WebSocket (openpi protocol)."""

    checkpoint: str  # checkpoint directory written by training (the stage's train.workdir)
    host: str = "127.0.0.1"
    port: int = 8000  # 0 = any free port (printed on start)
    max_batch: int = 8  # most requests per device batch (batch sizes 1, 2, 4, ... are compiled)
    batch_wait_ms: float = 0.0  # wait this long after a request for others to batch with it
    max_request_bytes: int = 16 << 20  # larger requests get a too_large error reply
    embodiment: str = ""  # embodiment spec to serve (default: the checkpoint config's data.embodiment)
    seed: int = 0
    warmup: bool = True  # compile all batch sizes before accepting connections
    # kernel choices (Policy.create): "lax" or "gemm" VAE convs, "xla" / "cudnn" / "auto" Motion-DiT
    # attention; default: "gemm" and "xla" on accelerators, the checkpoint config's on CPU
    vae_conv_impl: str = ""
    motion_attention: str = ""
    # where a call's request and result live: "pinned_view", "pinned_out", "device" or "pinned_host"
    # (Policy.host_transfer; "" = its default, wam_jax.policy.DEFAULT_HOST_TRANSFER)
    host_transfer: str = ""
    spin_wait: bool = False  # poll each call's result instead of sleeping on it (Policy.spin_wait; one busy core)


def main(argv: list[str] | None = None) -> None:
    args = tyro.cli(ServeArgs, args=sys.argv[1:] if argv is None else argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stdout, format="%(asctime)s %(name)s: %(message)s")
    from wam_jax.policy import load_policy
    from wam_jax.serving.server import PolicyServer

    policy = load_policy(args.checkpoint, embodiment=args.embodiment or None, max_batch=args.max_batch,
                         seed=args.seed, vae_conv_impl=args.vae_conv_impl or None,
                         motion_attention=args.motion_attention or None,
                         **({"host_transfer": args.host_transfer} if args.host_transfer else {}))
    policy.spin_wait = args.spin_wait
    if args.warmup:
        times = policy.warmup()
        print("compiled batch sizes: " + ", ".join(f"{b}: {t:.1f}s" for b, t in times.items()), flush=True)
    server = PolicyServer(policy, args.host, args.port, max_batch=args.max_batch,
                          batch_wait_ms=args.batch_wait_ms, max_request_bytes=args.max_request_bytes)
    try:
        server.serve_forever()
    except KeyboardInterrupt:
        pass


if __name__ == "__main__":
    main()
