"""Reference returns on the physical patrol (`patrolbook/PatrolAisle-v1`), per seed, cached.

On the same episodes (one seed = one episode, `env.reset(seed=seed)`):

- **optimum**: the hindsight-optimal plan of `planner.optimal_plan` (it sees the future
  floor), replayed in the env;
- **causal**: `causal_policy` (defined here: training needs neither it nor the planner),
  which reads only the frame and its speed and states its priors about the unseen floor,
  with its speed cap chosen on `baselines.TUNING_SEEDS` (`tune_cap`);
- **greedy**: `baselines.greedy_policy`, the frame's oracle speed under the limit;
- **const**: the best constant speed, chosen on `baselines.TUNING_SEEDS` in v1;
- **random**: `baselines.random_policy(seed)`.

    normalized score = (R - R_const) / (R_optimum - R_const)

with R a mean undiscounted return over the seeds: 0 at the best constant speed, 1 at the
hindsight optimum. Returns depend only on the code of the simulation, the config and the
seed, so they are cached in a JSON file keyed by the code of those modules and the
config; every finished seed is written at once (atomically), so an interrupted run keeps it.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from .baselines import (SPEED_GRID_STEP, Policy, actor_policy, best_constant_speed, constant_policy,
                        greedy_policy, make_env, random_policy, rollout, speed_grid, speed_search)
from . import parallel
from .config import PatrolConfig
from .env import ENV_ID_V1, speed_to_action
from .evaluate import normalized_score
from .planner import DS, LEVELS_PER_STEP, optimal_plan, window_entropies
from .reward import gray, oracle_speed
from .seeds import EVAL_SEED0, TUNING_SEEDS, check_eval_seeds
from .storage import atomic_write_text, source_digest

POLICIES = ("optimum", "causal", "greedy", "const", "random")
CODE_MODULES = ("baselines", "camera", "config", "env", "evaluate", "parallel", "planner",
                "references", "reward", "seeds", "world")
"""The modules whose source determines the references (the cache key hashes them)."""

CAUSAL_BAND = 16
"""Leading columns whose continuation the causal reference assumes, pixels (1 m at the
defaults)."""


def causal_policy(cfg: PatrolConfig, v_cap: float | None = None, band: int = CAUSAL_BAND,
                  knows_direction: bool = False) -> Policy:
    """A planner that sees what a v1 agent sees, the frame and its own speed, with two
    priors about the floor it cannot see:

    - *continuation*: the crowd at the leading edge continues (the unseen floor repeats
      the leading `band` columns). From the frame so extended it predicts the oracle
      speed v*(d) of the frame d metres ahead (d = 0 .. w_fov, one column apart) and
      commands the fastest speed from which it can still brake to every v*(d) in time:
      min_d sqrt(v*(d)^2 + 2 a_max d);
    - *caution*: a crowd may begin just beyond the frame at any moment, so it never
      commands more than `v_cap` m/s (None: no cap; `tune_cap` chooses one).

    The frame does not show which way the robot drives. Unless `knows_direction` (then it
    reads `info["direction"]`, which the agent's observation does not carry), both edges
    lead: it takes the lower command of the two.
    """
    n = cfg.frame_size
    if not 1 <= band <= n:
        raise ValueError(f"band must be 1..frame_size ({n}) columns, got {band}")
    if v_cap is not None and not cfg.v_min <= v_cap <= cfg.v_max:
        raise ValueError(f"v_cap must lie in [v_min, v_max] = [{cfg.v_min}, {cfg.v_max}], "
                         f"got {v_cap}")
    d = np.arange(n + 1) / cfg.px_per_m  # look-ahead distances, m
    cap = cfg.v_max if v_cap is None else v_cap

    reps = -(-n // band)

    def commands(g):  # (travelling left, travelling right), from one extended frame
        left = np.tile(g[:, band - 1::-1], (1, reps))[:, :n][:, ::-1]
        right = np.tile(g[:, n - band:], (1, reps))[:, :n]
        e = window_entropies(np.concatenate([left, g, right], axis=1), n)
        v_star = oracle_speed(e, cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
        brake = np.sqrt(np.stack([v_star[n::-1], v_star[n:]]) ** 2 + 2 * cfg.a_max * d)
        return brake.min(axis=1)  # window n + k (k = -n..n) is the frame k columns on

    def act(obs, info):
        v_left, v_right = commands(gray(obs["image"]))
        if knows_direction:
            v_cmd = v_right if info["direction"] > 0 else v_left
        else:
            v_cmd = min(v_left, v_right)
        return np.array([speed_to_action(min(float(v_cmd), cap), cfg)])
    return act


def tune_cap(cfg: PatrolConfig, seeds=TUNING_SEEDS, step: float = SPEED_GRID_STEP,
             workers: int = 2) -> tuple[float, np.ndarray, np.ndarray]:
    """Grid search, as for the best constant speed, for the `v_cap` of `causal_policy`
    with the best mean return on `seeds` (tuning seeds: below 100,000) in PatrolAisle-v1.
    Returns (best cap, grid, mean return at each grid cap)."""
    return speed_search(cfg, ENV_ID_V1, capped_causal_policy, speed_grid(cfg, step), seeds, workers)


def capped_causal_policy(v_cap: float, cfg: PatrolConfig) -> Policy:
    """`causal_policy(cfg, v_cap)`, with the arguments in `constant_policy`'s order."""
    return causal_policy(cfg, v_cap)


def cache_key(cfg: PatrolConfig) -> dict:
    """What the references depend on: code, config, DP grid, causal prior, tuning seeds."""
    return {"code": source_digest(CODE_MODULES), "env_config": json.loads(json.dumps(cfg.to_dict())),
            "grid": [DS, LEVELS_PER_STEP], "causal_band": CAUSAL_BAND,
            "tuning_seeds": list(TUNING_SEEDS)}


def physical_references(cfg: PatrolConfig | None = None, seeds=range(EVAL_SEED0, EVAL_SEED0 + 10),
                        cache: str | os.PathLike | None = None, workers: int = 2) -> dict:
    """Per-seed returns of every reference policy on PatrolAisle-v1, and their summary.

    Returns dict(seeds, const_speed, v_cap and cap_curve (the causal reference's cap and
    `tune_cap`'s (grid, mean returns) on the tuning seeds),
    returns={policy: [return per seed]},
    mean={policy: mean return}, normalized={policy: normalized score of the means}).
    `cache` is a JSON file (None: compute without caching). What is not cached is computed
    `workers` processes at a time (the same numbers as one at a time).
    """
    cfg = cfg or PatrolConfig()
    seeds = [_seed(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    key = cache_key(cfg)
    entries = _read(cache)
    found = {e.get("seed"): e for e in entries if e.get("key") == key}
    if "const" not in found:
        v_const, _, _ = best_constant_speed(cfg, env_id=ENV_ID_V1, workers=workers)
        found["const"] = {"key": key, "seed": "const", "const_speed": v_const}
        entries = _write(cache, entries, found["const"])
    if "cap" not in found:
        v_cap, caps, cap_returns = tune_cap(cfg, workers=workers)
        found["cap"] = {"key": key, "seed": "cap", "v_cap": v_cap, "caps": caps.tolist(),
                        "cap_returns": cap_returns.tolist()}
        entries = _write(cache, entries, found["cap"])
    v_const, v_cap = found["const"]["const_speed"], found["cap"]["v_cap"]
    todo = [s for s in dict.fromkeys(seeds) if s not in found]
    if todo:
        tasks = [(cfg, s, v_const, v_cap) for s in todo]
        for s, returns in zip(todo, parallel.pool_map(_returns, tasks, workers)):
            found[s] = {"key": key, "seed": s, "returns": returns}
            entries = _write(cache, entries, found[s])  # each seed as it is done
    returns = {p: [found[s]["returns"][p] for s in seeds] for p in POLICIES}
    mean = {p: float(np.mean(r)) for p, r in returns.items()}
    return {"seeds": seeds, "const_speed": v_const, "v_cap": v_cap,
            "cap_curve": (np.array(found["cap"]["caps"]), np.array(found["cap"]["cap_returns"])),
            "returns": returns, "mean": mean,
            "normalized": {p: normalized_score(mean[p], mean["const"], mean["optimum"])
                           for p in POLICIES}}


def evaluate_physical(actor, cfg: PatrolConfig, seeds, cache: str | os.PathLike | None = None) -> dict:
    """The noise-free actor on PatrolAisle-v1 and the references on the same episodes.

    ``normalized_score`` is the actor's normalized score (0: the best constant speed, 1: the
    hindsight optimum), ``greedy_score`` and ``causal_score`` those of the greedy policy and
    the causal reference; returns are means over `seeds` (evaluation seeds only), and
    ``agent_returns`` lists the actor's per seed."""
    seeds = check_eval_seeds(seeds)
    ref = physical_references(cfg, seeds, cache)
    env = make_env(cfg, ENV_ID_V1)
    actor.eval()
    returns = [rollout(env, actor_policy(actor), s).ret for s in seeds]
    r_agent = float(np.mean(returns))
    mean = ref["mean"]
    return {"episodes": len(seeds), "seeds": [seeds[0], seeds[-1]], "agent": r_agent,
            "optimum": mean["optimum"], "causal": mean["causal"], "greedy": mean["greedy"],
            "best_constant": mean["const"], "best_constant_speed": ref["const_speed"],
            "random": mean["random"],
            "normalized_score": normalized_score(r_agent, mean["const"], mean["optimum"]),
            "greedy_score": ref["normalized"]["greedy"],
            "causal_score": ref["normalized"]["causal"], "agent_returns": returns}


def _returns(cfg: PatrolConfig, seed: int, v_const: float, v_cap: float) -> dict:
    env = make_env(cfg, ENV_ID_V1)
    plan = optimal_plan(cfg, seed)
    actions = iter(plan.actions(cfg))
    replay = rollout(env, lambda obs, info: next(actions), seed).ret
    if not np.isclose(replay, plan.ret, rtol=0, atol=1e-9):
        raise RuntimeError(f"seed {seed}: the plan earns {replay} in the env but the planner "
                           f"reports {plan.ret}")
    return {"optimum": replay,
            "causal": rollout(env, causal_policy(cfg, v_cap), seed).ret,
            "greedy": rollout(env, greedy_policy(cfg), seed).ret,
            "const": rollout(env, constant_policy(v_const, cfg), seed).ret,
            "random": rollout(env, random_policy(seed), seed).ret}


def _seed(s) -> int:
    if isinstance(s, bool) or not isinstance(s, (int, np.integer)) or s < 0:
        raise ValueError(f"seeds must be non-negative integers, got {s!r}")
    return int(s)


def _read(cache) -> list:
    if cache is None or not Path(cache).exists():
        return []
    try:
        entries = json.loads(Path(cache).read_text())
    except (OSError, ValueError):
        return []
    return entries if isinstance(entries, list) else []


def _write(cache, entries: list, entry: dict) -> list:
    entries = [e for e in entries
               if not (e.get("key") == entry["key"] and e.get("seed") == entry["seed"])]
    entries.append(entry)
    if cache is not None:
        Path(cache).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(Path(cache), json.dumps(entries, indent=1))
    return entries
