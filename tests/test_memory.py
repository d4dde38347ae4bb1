"""Memory stays flat over long runs: the environment over 100,000 steps with resets, and
Grad-CAM over 3,000 calls (resident set size from /proc/self/statm, Linux)."""

from __future__ import annotations

import gc
import os
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch

import patrolbook
from patrolbook import gradcam
from patrolbook.train import TrainConfig, build_actor_critic

STATM = Path("/proc/self/statm")
pytestmark = pytest.mark.skipif(not STATM.exists(), reason="needs /proc/self/statm (Linux)")


def rss_mb() -> float:
    gc.collect()
    return int(STATM.read_text().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def test_env_memory_is_flat_over_100000_steps_with_resets():
    env = gym.make(patrolbook.ENV_ID)
    a = np.zeros(1, np.float32)
    env.reset(seed=0)
    resets = 0
    warm_up = 30_000  # the allocator's pools settle (+~1 MB over ~40 episodes), then stay
    for t in range(warm_up + 100_000):
        if t == warm_up:
            before, resets = rss_mb(), 0
        if env.step(a)[3]:
            env.reset()
            resets += 1
    growth = rss_mb() - before
    assert resets >= 100_000 // env.unwrapped.cfg.horizon
    assert growth < 1.0, f"RSS grew by {growth:.2f} MB over 100,000 steps"


@pytest.fixture
def one_thread():  # tiny nets: extra threads only spin
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_gradcam_memory_is_flat_over_3000_calls(one_thread):
    actor = build_actor_critic(TrainConfig(c1=4, c2=4, hidden=8)).actor
    frames = np.random.default_rng(0).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    for k in range(3_200):
        if k == 200:
            before = rss_mb()
        maps = gradcam.gradcam(actor, None, frames)
    assert maps.shape == (2, 32, 32) and np.isfinite(maps).all()
    growth = rss_mb() - before
    assert growth < 1.0, f"RSS grew by {growth:.2f} MB over 3,000 Grad-CAM calls"
