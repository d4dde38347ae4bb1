"""Physical patrol (PatrolAisle-v1) throughput: steps/s through gymnasium.make with the
default config, random actions, one process, resets included. Budget: 3,000 steps per
second; the verdict uses steps per CPU-second, which a shared machine's load moves less."""

from __future__ import annotations

import numpy as np

import patrolbook
from patrolbook.baselines import make_env

from .bench_env import STEPS, _steps_per_second

BUDGET = 3_000  # steps/s, single process


def main() -> int:
    env = make_env(env_id=patrolbook.ENV_ID_V1)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, size=(STEPS, 1)).astype(np.float32)
    runs = [_steps_per_second(env, actions) for _ in range(3)]
    best, cpu = max(r[0] for r in runs), max(r[1] for r in runs)  # best of 3: least disturbed
    ok = cpu >= BUDGET
    print(f"env v1 (gymnasium.make, default config, random actions): {best:,.0f} steps/s wall, "
          f"{cpu:,.0f} steps per CPU-second (best of 3 x {STEPS:,} steps, resets included); "
          f"budget {BUDGET:,}: {'ok' if ok else 'OVER BUDGET'}")
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
