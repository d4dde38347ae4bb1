"""The allocator setting the Makefile exports: one ``train.update`` of each patrol's default
config (1 thread, as in training) with glibc's default thresholds and with the Makefile's.

glibc hands large freed blocks back to the kernel (blocks above its mmap threshold, and the
top of the heap beyond its trim threshold), so the activations of a batch of 64 frames (up to
4 MiB a tensor) can come back at each update as fresh pages that fault in on first touch.
``MALLOC_MMAP_THRESHOLD_`` and ``MALLOC_TRIM_THRESHOLD_`` keep them in the heap for reuse.
The variables are read when a process starts, so each variant
runs in a child process. ``tests/test_allocator.py`` checks that the weights are the same.
"""

from __future__ import annotations

import os
import subprocess
import sys

ALLOCATOR_ENV = ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")
UPDATES = 40


def child(env_id: str) -> None:
    """Print the mean milliseconds of one update of `env_id`'s defaults (after 3 warm-ups)."""
    import torch

    from bench.bench_train import update_ms
    from patrolbook.config import TrainConfig

    cfg = TrainConfig.for_env(env_id)
    torch.use_deterministic_algorithms(True)  # as in training
    print(update_ms(cfg, cfg.threads, n=UPDATES))


def _ms(env_id: str, allocator: bool) -> float:
    env = {k: v for k, v in os.environ.items() if allocator or k not in ALLOCATOR_ENV}
    code = f"from bench.bench_allocator import child; child({env_id!r})"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                         check=True, cwd=os.path.dirname(os.path.dirname(__file__)))
    return float(out.stdout.split()[-1])


def main() -> None:
    from patrolbook import ENV_ID, ENV_ID_V1

    have = {k: os.environ.get(k) for k in ALLOCATOR_ENV}
    if not all(have.values()):
        print(f"the allocator variables are not set ({have}); run it with make bench")
        return
    print("one train.update, default config, 1 thread:  glibc defaults   Makefile's   speed-up")
    for env_id in (ENV_ID, ENV_ID_V1):
        plain, tuned = _ms(env_id, False), _ms(env_id, True)
        print(f"  {env_id:<36}{plain:9.1f} ms{tuned:11.1f} ms{plain / tuned:9.2f}x")
