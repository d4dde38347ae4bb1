"""Training throughput: env steps/s and gradient updates/s of a short DDPG run with each
patrol's default TrainConfig; the share of the wall time that the updates take (the same run with
and without updates); then the cost of one ``train.update``: one shared encoder against
two, at batch 32 and 64, and at 1 and 2 torch threads.

Kept short: 1,500 env steps per patrol (1,000 updates on v0, 500 on v1).
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import torch

from patrolbook import ENV_ID, ENV_ID_V1  # (registers the envs)
from patrolbook.ddpg import ReplayBuffer, make_target
from patrolbook.train import TrainConfig, build_actor_critic, make_optimizers, train, update

STEPS = 1_500
LEARNING_STARTS = 500


def update_ms(cfg: TrainConfig, threads: int, n: int = 30) -> float:
    """Mean milliseconds of the library's own update over n calls, after 3 warm-up calls, on a
    buffer of random observations of `cfg`'s patrol."""
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    ac = build_actor_critic(cfg)
    targ = make_target(ac)
    opts = make_optimizers(cfg, ac)
    rng = np.random.default_rng(0)
    space = gym.make(cfg.env_id).observation_space
    space.seed(0)
    buf = ReplayBuffer(space, capacity=256)
    for _ in range(256):
        o = space.sample()
        buf.add(o, rng.uniform(-1, 1, 1), -0.01, o, False)
    for _ in range(3):
        update(cfg, ac, targ, opts, buf.sample(cfg.batch_size, rng))
    t0 = time.perf_counter()
    for _ in range(n):
        update(cfg, ac, targ, opts, buf.sample(cfg.batch_size, rng))
    return (time.perf_counter() - t0) / n * 1e3


def _loop_shares(env_id: str) -> TrainConfig:
    """Time a short run of `env_id`'s defaults with and without its updates; print the rates."""
    cfg = TrainConfig.for_env(env_id, total_steps=STEPS, learning_starts=LEARNING_STARTS,
                              val_every=0, val_episodes=0)
    t = train(cfg, progress=False).timing
    t0 = train(cfg.replace(learning_starts=STEPS - 1), progress=False).timing  # one update
    update_s = t["total"] - t0["total"]
    print(f"training ({env_id} defaults, {STEPS:,} env steps, {t['updates']:,} updates, "
          f"batch {cfg.batch_size}, threads {cfg.threads}): {t['total']:.1f} s wall")
    print(f"  env steps/s (whole loop):          {STEPS / t['total']:8.1f}")
    print(f"  env steps/s (loop without updates): {STEPS / t0['total']:8.1f}")
    print(f"  gradient updates/s:                {(t['updates'] - 1) / update_s:8.1f} "
          f"({update_s / (t['updates'] - 1) * 1e3:.1f} ms per critic+actor update)")
    print(f"  share of the wall time in updates: {update_s / t['total']:6.1%}")
    return cfg


def main() -> None:
    cfg = _loop_shares(ENV_ID)
    _loop_shares(ENV_ID_V1)
    print(f"one train.update, {cfg.threads} thread(s):   batch 32    batch 64")
    for shared in (True, False):
        ms = [update_ms(cfg.replace(shared_encoder=shared, batch_size=bs), cfg.threads)
              for bs in (32, 64)]
        name = "shared encoder" if shared else "separate encoders"
        print(f"  {name:<30}{ms[0]:7.1f} ms {ms[1]:7.1f} ms")
    for threads in (1, 2):
        print(f"  default config at {threads} thread(s): {update_ms(cfg, threads):.1f} ms")
    torch.set_num_threads(cfg.threads)


if __name__ == "__main__":
    main()
