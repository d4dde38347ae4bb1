"""Policies that need no learning, and one rollout function that every policy goes through.

- the **oracle** drives at the per-frame optimum `v*` (it reads `info["oracle_speed"]`, which
  the env computes from the current frame's entropy; a trained agent never reads `info`);
- a **constant** speed, and the best constant speed found by a grid search on tuning seeds;
- **random** actions;
- on the physical patrol (v1), the **greedy** policy under the acceleration limit (the
  causal reference and the hindsight optimum are in `references` and `planner`).

The normalized score puts the best constant speed at 0, and at 1 the oracle on the
memoryless patrol (v0) or the hindsight optimum (`planner`) on the physical patrol (v1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import gymnasium as gym
import numpy as np

from .config import PatrolConfig
from .env import ENV_ID, speed_to_action
from .parallel import pool_map
from .seeds import TUNING_SEEDS, check_tuning_seeds

Policy = Callable[[np.ndarray, dict], np.ndarray]
"""A policy maps (observation, info) to an action of shape (1,) in [-1, 1]."""

SPEED_GRID_STEP = 0.05
"""Resolution of the constant-speed grid search, m/s."""


@dataclass
class Rollout:
    """One episode, step by step. Arrays have one entry per step t = 0..T-1."""
    seed: int
    rewards: np.ndarray
    speeds: np.ndarray          # m/s, applied at step t
    entropies: np.ndarray       # E_f of the frame the speed was chosen on
    oracle_speeds: np.ndarray   # v* of that frame
    positions: np.ndarray       # robot position when that frame was taken, m
    directions: np.ndarray
    zones: list = field(default_factory=list)
    frames: np.ndarray | None = None

    @property
    def ret(self) -> float:
        """The undiscounted return, the sum of rewards."""
        return float(self.rewards.sum())


def oracle_policy(cfg: PatrolConfig) -> Policy:
    """Drive at the oracle speed of the current frame (`info["oracle_speed"]`)."""
    return lambda obs, info: np.array([speed_to_action(info["oracle_speed"], cfg)], np.float32)


def constant_policy(v: float, cfg: PatrolConfig) -> Policy:
    """Drive at `v` m/s whatever the camera sees."""
    if not cfg.v_min <= v <= cfg.v_max:
        raise ValueError(f"constant speed {v} m/s is outside [v_min, v_max] = "
                         f"[{cfg.v_min}, {cfg.v_max}]")
    a = np.array([speed_to_action(v, cfg)], np.float32)
    return lambda obs, info: a


def random_policy(seed: int) -> Policy:
    """Uniform random actions in [-1, 1], from their own seeded generator."""
    rng = np.random.default_rng(seed)
    return lambda obs, info: rng.uniform(-1.0, 1.0, size=1).astype(np.float32)


def actor_policy(actor) -> Policy:
    """A trained actor without exploration noise: (obs, info) -> action (1,) float32."""
    import torch  # only this policy needs torch; the others are numpy

    from patrolbook.nets import as_batch

    def policy(obs, info):
        with torch.no_grad():
            return actor(as_batch(obs)).numpy()[0]
    return policy


def make_env(cfg: PatrolConfig | None = None, env_id: str = ENV_ID, **kwargs) -> gym.Env:
    """`gymnasium.make` of the patrol environment `env_id` (v0 unless told) with the config."""
    return gym.make(env_id, config=cfg or PatrolConfig(), **kwargs)


def rollout(env: gym.Env, policy: Policy, seed: int, keep_frames: bool = False,
            on_step: Callable[[gym.Env, np.ndarray], None] | None = None) -> Rollout:
    """Run one full episode from `env.reset(seed=seed)` and record it.

    `on_step(env.unwrapped, obs)` is called on every observation before the policy acts:
    the place to read the simulator's ground truth (people masks, re-renders) for that frame.
    """
    obs, info = env.reset(seed=seed)
    rec = {k: [] for k in ("rewards", "speeds", "entropies", "oracle_speeds", "positions",
                           "directions")}
    frames = []
    done = False
    while not done:
        if keep_frames:  # the camera image (on v1, the dict observation's "image")
            frames.append(obs["image"] if isinstance(obs, dict) else obs)
        if on_step is not None:
            on_step(env.unwrapped, obs)
        before = info
        obs, r, terminated, truncated, info = env.step(policy(obs, info))
        for k, v in (("rewards", r), ("speeds", info["speed"]), ("entropies", before["entropy"]),
                     ("oracle_speeds", before["oracle_speed"]),
                     ("positions", before["position"]), ("directions", before["direction"])):
            rec[k].append(v)
        done = terminated or truncated
    return Rollout(seed=seed, zones=env.unwrapped.crowd_zones,
                   frames=np.stack(frames) if keep_frames else None,
                   **{k: np.asarray(v, dtype=np.float64) for k, v in rec.items()})


def mean_return(env: gym.Env, policy: Policy, seeds) -> float:
    return float(np.mean([rollout(env, policy, s).ret for s in seeds]))


def speed_grid(cfg: PatrolConfig, step: float = SPEED_GRID_STEP) -> np.ndarray:
    """Speeds v_min, v_min + step, ..., v_max (v_max included)."""
    n = int(np.floor((cfg.v_max - cfg.v_min) / step + 1e-9))
    return np.unique(np.append(cfg.v_min + step * np.arange(n + 1), cfg.v_max))


def best_constant_speed(cfg: PatrolConfig | None = None, seeds=TUNING_SEEDS,
                        step: float = SPEED_GRID_STEP, env_id: str = ENV_ID,
                        workers: int = 2) -> tuple[float, np.ndarray, np.ndarray]:
    """Grid search for the constant speed with the best mean return on `seeds`.

    Costs len(grid) * len(seeds) episodes: 36 * 5 = 180 episodes (126,000 steps) at the
    defaults, run `workers` at a time. Returns (best speed, grid, mean return at each speed).
    """
    cfg = cfg or PatrolConfig()
    return speed_search(cfg, env_id, constant_policy, speed_grid(cfg, step), seeds, workers)


def speed_search(cfg: PatrolConfig, env_id: str, policy_of: Callable[[float, PatrolConfig], Policy],
                 grid: np.ndarray, seeds, workers: int = 2) -> tuple[float, np.ndarray, np.ndarray]:
    """The v of `grid` whose `policy_of(v, cfg)` has the best mean return on the tuning
    `seeds` in `env_id`: (best v, grid, mean return at each v).

    The episodes run `workers` at a time (`parallel.pool_map`), each seeded, so the numbers
    are those of one episode after another. The tasks are sent to spawned processes, so
    `policy_of` must be picklable: a module-level function, such as `constant_policy`.
    """
    check_tuning_seeds(seeds)
    seeds = [int(s) for s in seeds]
    tasks = [(cfg, env_id, policy_of, v, s) for v in grid for s in seeds]
    rets = list(pool_map(_episode_return, tasks, workers))
    n = len(seeds)  # each v's mean over its seeds in order, as mean_return takes it
    returns = np.array([float(np.mean(rets[i * n:(i + 1) * n])) for i in range(len(grid))])
    return float(grid[int(np.argmax(returns))]), grid, returns


def _episode_return(cfg: PatrolConfig, env_id: str, policy_of, v: float, seed: int) -> float:
    return rollout(make_env(cfg, env_id), policy_of(v, cfg), seed).ret


# --- references on the physical patrol (PatrolAisle-v1) ---------------------------------
def greedy_policy(cfg: PatrolConfig) -> Policy:
    """Under the acceleration limit, chase the current frame's oracle speed v*
    (`info["oracle_speed"]`): v_cmd = clip(v*, v - a_max/fps, v + a_max/fps), v the
    actual speed."""
    step = cfg.a_max / cfg.fps

    def act(obs, info):
        v = info["speed"]
        return np.array([speed_to_action(min(max(info["oracle_speed"], v - step), v + step),
                                         cfg)])
    return act
