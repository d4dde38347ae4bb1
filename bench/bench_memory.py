"""Memory over long runs: resident set size (RSS, /proc/self/statm) of the environment
over 200,000 steps with resets, read every 20,000 steps, and of 3,000 Grad-CAM calls.

Prints the growth after a warm-up of 30,000 steps (the allocator's pools settle over the
first ~40 episodes) and writes the RSS curve to bench/out/memory.png."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import numpy as np

import patrolbook  # noqa: F401  (registers the env)
from patrolbook.baselines import make_env

STATM = Path("/proc/self/statm")
WARM_UP, STEPS, EVERY = 30_000, 200_000, 20_000
OUT = Path(__file__).resolve().parent / "out"


def rss_mb() -> float:
    gc.collect()
    return int(STATM.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def env_rss_curve() -> tuple[list[int], list[float]]:
    """RSS (MB) after every EVERY steps, from the end of the warm-up."""
    env, a = make_env(), np.zeros(1, np.float32)
    env.reset(seed=0)
    steps, rss = [], []
    for t in range(WARM_UP + STEPS + 1):
        if t >= WARM_UP and (t - WARM_UP) % EVERY == 0:
            steps.append(t - WARM_UP)
            rss.append(rss_mb())
        if env.step(a)[3]:
            env.reset()
    return steps, rss


def gradcam_growth_mb(calls: int = 3_000) -> float:
    import torch

    from patrolbook import gradcam
    from patrolbook.train import TrainConfig, build_actor_critic
    torch.set_num_threads(1)
    actor = build_actor_critic(TrainConfig()).actor
    frames = np.random.default_rng(0).integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    for _ in range(200):
        gradcam.gradcam(actor, None, frames)
    before = rss_mb()
    for _ in range(calls):
        gradcam.gradcam(actor, None, frames)
    return rss_mb() - before


def plot(steps, rss) -> Path:
    import matplotlib.pyplot as plt
    OUT.mkdir(exist_ok=True)
    fig, ax = plt.subplots(figsize=(5, 3))
    ax.plot(np.array(steps) / 1000, np.array(rss) - rss[0], marker="o")
    ax.set(xlabel="environment steps after warm-up (thousands)", ylabel="RSS growth, MB",
           title="environment memory, default config, with resets")
    ax.set_ylim(min(-1.0, ax.get_ylim()[0]), max(1.0, ax.get_ylim()[1]))
    fig.tight_layout()
    fig.savefig(OUT / "memory.png", dpi=100)
    plt.close(fig)
    return OUT / "memory.png"


def main() -> int:
    if not STATM.exists():
        print("memory: needs /proc/self/statm (Linux); skipped")
        return 0
    steps, rss = env_rss_curve()
    print(f"env RSS growth over {STEPS:,} steps with resets: {rss[-1] - rss[0]:+.2f} MB "
          f"({(rss[-1] - rss[0]) * 2**20 / STEPS:+.3f} bytes/step); every {EVERY:,} steps: "
          + " ".join(f"{r - rss[0]:+.2f}" for r in rss))
    print(f"  figure: {plot(steps, rss)}")
    print(f"Grad-CAM RSS growth over 3,000 calls (default actor, 2 frames): "
          f"{gradcam_growth_mb():+.2f} MB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
