"""How good is the scripted Push-T pusher that records ``wamkit data pusht``? Against random actions.

    cd benchmarks && ../.venv/bin/python pusht_pusher.py [--episodes 20] [--max-steps 300]

Rolls out :class:`wamkit.runtime.sim.pusht.ScriptedPusher` and uniform random targets from gym
seeds 0..N-1 (the recorder's rollout seeds) at 96 × 96, and prints per policy the success rate
(coverage > 95 %, gym-pusht's rule), the mean and median final coverage, the mean best reward
(coverage / 0.95 capped at 1, what lerobot-eval reports as max_reward) and the rollouts per second.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from wamkit.runtime.sim.pusht import IMAGE_SIZE, MAX_STEPS, PushTSim, ScriptedPusher


def run(policy: str, episodes: int, max_steps: int) -> dict[str, float]:
    sim = PushTSim(IMAGE_SIZE, max_steps)
    rng = np.random.default_rng(0)
    success, final, best = [], [], []
    t0 = time.perf_counter()
    try:
        for seed in range(episodes):
            pusher = ScriptedPusher(seed=seed)
            obs, top, cov, ok = sim.reset(seed), 0.0, 0.0, False
            for _ in range(max_steps):
                action = pusher.act(obs) if policy == "pusher" else rng.uniform(0, 512, 2)
                obs, ok, done, info = sim.step(action)
                cov = float(info["coverage"])
                top = max(top, info["reward"])
                if ok or done:
                    break
            success.append(ok)
            final.append(cov)
            best.append(top)
    finally:
        sim.close()
    return {"success": float(np.mean(success)), "final_mean": float(np.mean(final)),
            "final_median": float(np.median(final)), "max_reward": float(np.mean(best)),
            "episodes_per_s": episodes / (time.perf_counter() - t0)}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--max-steps", type=int, default=MAX_STEPS)
    args = p.parse_args()
    print(f"{args.episodes} episodes (gym seeds 0..{args.episodes - 1}), at most {args.max_steps} steps, 96x96")
    for policy in ("pusher", "random"):
        r = run(policy, args.episodes, args.max_steps)
        print(f"  {policy:7s} success {100 * r['success']:.0f} %  final coverage mean {r['final_mean']:.2f} "
              f"median {r['final_median']:.2f}  mean max reward {r['max_reward']:.2f}  "
              f"({r['episodes_per_s']:.2f} episodes/s)")


if __name__ == "__main__":
    main()
