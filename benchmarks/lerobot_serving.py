"""Latency of a wamkit policy through lerobot's tools vs wamkit's own inference, one run.

    cd benchmarks && ../.venv/bin/python lerobot_serving.py --checkpoint ../runs/mt-wam [--rounds 7]

Exports the checkpoint (``wamkit export``) to a temporary folder, then per round, interleaved:

* ``local``: ``wamkit.load_policy(folder).predict_chunk`` (one replan, dataset units);
* ``factory``: the same chunk through lerobot's factory-loaded ``WamkitPolicy`` and its
  processors (preprocessor, ``predict_action_chunk``, postprocessor per action);
* ``server``: lerobot's async-inference ``PolicyServer`` on a loopback port — one raw
  observation sent in chunks (``SendObservations``) and one ``GetActions`` round trip
  (pickling, gRPC, the server's observation conversion, processors and inference).

Prints the median milliseconds per chunk of each and the ratios to ``local``, and checks that
the three give the same actions under the same seed.
"""

from __future__ import annotations

import argparse
import json
import pickle
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--checkpoint", required=True, type=Path)
    p.add_argument("--rounds", type=int, default=7)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args()
    torch.set_num_threads(args.threads)

    import wamkit
    from lerobot.async_inference.helpers import RemotePolicyConfig, TimedObservation
    from lerobot.configs.policies import PreTrainedConfig
    from lerobot.policies.factory import get_policy_class, make_pre_post_processors
    from lerobot.transport import services_pb2
    from lerobot.transport.utils import send_bytes_in_chunks
    from lerobot_policy_wamkit.export import export
    from lerobot_policy_wamkit.serve import local_server, robot_features

    folder = export(args.checkpoint, Path(tempfile.mkdtemp()) / "policy")
    local = wamkit.load_policy(folder)
    cfg = PreTrainedConfig.from_pretrained(folder)
    cfg.pretrained_path = folder
    policy = get_policy_class("wamkit").from_pretrained(folder, config=cfg)
    pre, post = make_pre_post_processors(cfg, pretrained_path=str(folder))
    h, w = local.image_size
    rng = np.random.default_rng(0)
    cams = {c: rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for c in local.cameras}
    state = rng.normal(size=local.normalizer.dim(local.config.data.state_key)).astype(np.float32)
    task = "push the puck to the goal"
    images = {c: torch.from_numpy(v).permute(2, 0, 1)[None].float() / 255 for c, v in cams.items()}
    batch = {f"observation.images.{c}": v for c, v in images.items()}
    batch.update({"observation.state": torch.from_numpy(state)[None], "task": [task]})
    n = local.horizon
    times: dict[str, list[float]] = {"local": [], "factory": [], "server": []}
    outs: dict[str, np.ndarray] = {}

    with local_server(fps=20, inference_latency=0.0, obs_queue_timeout=60) as stub:
        stub.Ready(services_pb2.Empty())
        stub.SendPolicyInstructions(services_pb2.PolicySetup(data=pickle.dumps(RemotePolicyConfig(
            policy_type="wamkit", pretrained_name_or_path=str(folder), lerobot_features=robot_features(folder),
            actions_per_chunk=n, device="cpu"))))
        raw = {**cams, **{f"state_{i}": float(v) for i, v in enumerate(state)}, "task": task}

        def run_local():
            return local.predict_chunk(images, torch.from_numpy(state)[None], [task])[0].numpy()

        def run_factory():
            chunk = policy.predict_action_chunk(pre(dict(batch)))
            return torch.stack([post(chunk[:, i]) for i in range(chunk.shape[1])], 1)[0].numpy()

        def run_server(step=[0]):  # noqa: B006 - a counter: each observation a new timestep
            step[0] += 1
            obs = TimedObservation(timestamp=time.time(), timestep=step[0], observation=raw, must_go=True)
            stub.SendObservations(send_bytes_in_chunks(pickle.dumps(obs), services_pb2.Observation, silent=True))
            return torch.stack([a.get_action() for a in pickle.loads(stub.GetActions(services_pb2.Empty()).data)]).numpy()

        runs = {"local": run_local, "factory": run_factory, "server": run_server}
        for name, fn in runs.items():  # warm-up + the same-seed check
            torch.manual_seed(0)
            outs[name] = fn()
        for _ in range(args.rounds):
            for name, fn in runs.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(1000 * (time.perf_counter() - t0))

    med = {k: statistics.median(v) for k, v in times.items()}
    same = {k: bool(np.array_equal(outs["local"], v)) for k, v in outs.items()}
    report = {"checkpoint": str(args.checkpoint), "rounds": args.rounds, "threads": args.threads, "chunk": n,
              "median_ms": {k: round(v, 1) for k, v in med.items()},
              "ratio_to_local": {k: round(v / med["local"], 3) for k, v in med.items()},
              "same_actions_as_local": same}
    print(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
