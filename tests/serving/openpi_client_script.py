"""Run by the OFFICIAL openpi-client package (its own numpy<2 virtualenv), not by our interpreter.

Usage: python openpi_client_script.py HOST PORT N_STEPS
Connects with ``openpi_client.websocket_client_policy.WebsocketClientPolicy``, reads the metadata,
drives ``ActionChunkBroker`` for N_STEPS control steps, checks that an unknown prompt raises openpi's
RuntimeError and that the connection keeps working afterwards, and prints one JSON line of findings.
Imports nothing from wam_jax.
"""

import json
import sys

import numpy as np
from openpi_client import action_chunk_broker, msgpack_numpy, websocket_client_policy


def main():
    host, port, n_steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    policy = websocket_client_policy.WebsocketClientPolicy(host, port)
    md = policy.get_server_metadata()
    rng = np.random.default_rng(0)

    def obs():
        o = {"image": rng.integers(0, 256, tuple(md["image_shape"]), dtype=np.uint8), "prompt": md["prompts"][0]}
        if md.get("raw_state_dim"):
            o["state"] = rng.uniform(-0.5, 0.5, (md["raw_state_dim"],)).astype(np.float32)
        else:
            o["state_normalized"] = rng.uniform(-1, 1, (md["state_dim"],)).astype(np.float32)
        return o

    full = policy.infer(obs())
    broker = action_chunk_broker.ActionChunkBroker(policy, action_horizon=md["action_horizon"] // 2)
    steps = [broker.infer(obs()) for _ in range(n_steps)]
    bad = obs()
    bad["prompt"] = "this prompt was never embedded"
    try:
        policy.infer(bad)
        error = None
    except RuntimeError as e:
        error = str(e)
    after = policy.infer(obs())
    # our encoding of the reply must decode with openpi's own msgpack_numpy as well (it just did); also
    # round-trip the reply through openpi's encoder to prove the types are plain numpy/python.
    msgpack_numpy.unpackb(msgpack_numpy.packb(after))
    print(json.dumps({
        "metadata_keys": sorted(md),
        "actions_shape": list(full["actions"].shape), "actions_dtype": str(full["actions"].dtype),
        "motion_tokens_shape": list(full["motion_tokens"].shape),
        "grippers_shape": list(full["grippers"].shape),
        "tokens_on_grid": bool(np.all(np.abs(full["motion_tokens"] * 16 - np.round(full["motion_tokens"] * 16)) < 1e-4)),
        "finite": bool(np.isfinite(full["actions"]).all()),
        "server_timing_keys": sorted(full["server_timing"]),
        "policy_timing_keys": sorted(full["policy_timing"]),
        "step_action_shapes": sorted({tuple(s["actions"].shape) for s in steps}),
        "error": error,
        "after_error_shape": list(after["actions"].shape),
    }))


if __name__ == "__main__":
    main()
