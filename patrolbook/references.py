"""Reference returns on the physical patrol (`patrolbook/PatrolAisle-v1`), per seed, cached.

On the same episodes (one seed = one episode, `env.reset(seed=seed)`):

- **optimum**: the hindsight-optimal plan of `planner.optimal_plan` (it sees the future
  floor), replayed in the env;
- **causal**: `baselines.causal_policy`, which reads only the frame and its speed;
- **greedy**: `baselines.greedy_policy`, the frame's oracle speed under the limit;
- **const**: the best constant speed, chosen on `baselines.TUNING_SEEDS` in v1;
- **random**: `baselines.random_policy(seed)`.

    normalized score = (R - R_const) / (R_optimum - R_const)

with R a mean undiscounted return over the seeds: 0 at the best constant speed, 1 at the
hindsight optimum. Returns depend only on the code of the simulation, the config and the
seed, so they are cached in a JSON file keyed by the source of those modules and the
config; every finished seed is written at once (atomically), so an interrupted run keeps it.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

from .baselines import (CAUSAL_BAND, TUNING_SEEDS, best_constant_speed, causal_policy,
                        constant_policy, greedy_policy, make_env, random_policy, rollout)
from .config import PatrolConfig
from .env import ENV_ID_V1
from .evaluate import normalized_score
from .planner import DS, LEVELS_PER_STEP, optimal_plan
from .train import _atomic_write_text

POLICIES = ("optimum", "causal", "greedy", "const", "random")
CODE_MODULES = ("baselines", "camera", "config", "env", "planner", "reward", "world")
"""The modules whose source determines the references (the cache key hashes them)."""
_PACKAGE = Path(__file__).resolve().parent


def cache_key(cfg: PatrolConfig) -> dict:
    """What the references depend on: code, config, DP grid, causal prior, tuning seeds."""
    h = hashlib.sha256()
    for name in CODE_MODULES:
        h.update(name.encode() + b"\0" + (_PACKAGE / f"{name}.py").read_bytes() + b"\0")
    return {"code": h.hexdigest()[:16], "env_config": json.loads(json.dumps(cfg.to_dict())),
            "grid": [DS, LEVELS_PER_STEP], "causal_band": CAUSAL_BAND,
            "tuning_seeds": list(TUNING_SEEDS)}


def physical_references(cfg: PatrolConfig | None = None, seeds=range(100_000, 100_010),
                        cache: str | os.PathLike | None = None) -> dict:
    """Per-seed returns of every reference policy on PatrolAisle-v1, and their summary.

    Returns dict(seeds, const_speed, returns={policy: [return per seed]},
    mean={policy: mean return}, normalized={policy: normalized score of the means}).
    `cache` is a JSON file (None: compute without caching).
    """
    cfg = cfg or PatrolConfig()
    seeds = [_seed(s) for s in seeds]
    if not seeds:
        raise ValueError("need at least one seed")
    key = cache_key(cfg)
    entries = _read(cache)
    found = {e.get("seed"): e for e in entries if e.get("key") == key}
    if "const" not in found:
        v_const, _, _ = best_constant_speed(cfg, TUNING_SEEDS, env_id=ENV_ID_V1)
        found["const"] = {"key": key, "seed": "const", "const_speed": v_const}
        entries = _write(cache, entries, found["const"])
    v_const = found["const"]["const_speed"]
    for s in seeds:
        if s not in found:
            found[s] = {"key": key, "seed": s, "returns": _returns(cfg, s, v_const)}
            entries = _write(cache, entries, found[s])
    returns = {p: [found[s]["returns"][p] for s in seeds] for p in POLICIES}
    mean = {p: float(np.mean(r)) for p, r in returns.items()}
    return {"seeds": seeds, "const_speed": v_const, "returns": returns, "mean": mean,
            "normalized": {p: normalized_score(mean[p], mean["const"], mean["optimum"])
                           for p in POLICIES}}


def _returns(cfg: PatrolConfig, seed: int, v_const: float) -> dict:
    env = make_env(cfg, ENV_ID_V1)
    plan = optimal_plan(cfg, seed)
    actions = iter(plan.actions(cfg))
    replay = rollout(env, lambda obs, info: next(actions), seed).ret
    if not np.isclose(replay, plan.ret, rtol=0, atol=1e-9):
        raise RuntimeError(f"seed {seed}: the plan earns {replay} in the env but the planner "
                           f"reports {plan.ret}")
    return {"optimum": replay,
            "causal": rollout(env, causal_policy(cfg), seed).ret,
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
        _atomic_write_text(Path(cache), json.dumps(entries, indent=1))
    return entries
