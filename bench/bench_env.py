"""Environment throughput: steps/s through gymnasium.make with the default config, random
actions, one process; and how a step's time splits between physics and the camera."""

from __future__ import annotations

import time

import numpy as np

import patrolbook  # noqa: F401  (registers the env)
from patrolbook.baselines import make_env
from patrolbook.reward import entropy

STEPS = 20_000


def _steps_per_second(env, actions) -> tuple[float, float]:
    """(steps per wall second, steps per CPU second of this process).

    On a shared machine the wall rate falls with the load; the CPU rate much less so."""
    env.reset(seed=0)
    t0, c0 = time.perf_counter(), time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return len(actions) / (time.perf_counter() - t0), len(actions) / (time.process_time() - c0)


def main() -> None:
    env = make_env()
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(STEPS, 1)).astype(np.float32)
    runs = [_steps_per_second(env, actions) for _ in range(3)]
    best, cpu = max(r[0] for r in runs), max(r[1] for r in runs)  # best of 3: least disturbed
    print(f"env (gymnasium.make, default config, random actions): {best:,.0f} steps/s wall, "
          f"{cpu:,.0f} steps per CPU-second (best of 3 x {STEPS:,} steps, resets included)")
    u = env.unwrapped
    u.reset(seed=0)
    n = 5_000
    t0 = time.process_time()
    for _ in range(n):
        u.world.step(1.0)
    t_world = (time.process_time() - t0) / n
    t0 = time.process_time()
    for _ in range(n):
        u.camera.frame(u.world)
    t_render = (time.process_time() - t0) / n
    t0 = time.process_time()
    for _ in range(n):
        entropy(u.camera.frame(u.world))
    t_cam = (time.process_time() - t0) / n
    total = 1.0 / cpu
    print(f"  per step (CPU time): {total * 1e6:.0f} us = physics + steering {t_world * 1e6:.0f} us, "
          f"camera + entropy {t_cam * 1e6:.0f} us ({1 / t_cam:,.0f} frames/s), "
          f"API and reward {(total - t_world - t_cam) * 1e6:.0f} us")
    print(f"  camera alone: {1 / t_render:,.0f} frames/s (CPU time, {len(u.people_in_view())} "
          f"people in view)")


if __name__ == "__main__":
    main()
