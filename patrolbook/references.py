"""Reference returns on the physical patrol (`patrolbook/PatrolAisle-v1`), per seed, cached.

On the same episodes (one seed = one episode, `env.reset(seed=seed)`):

- **optimum**: the hindsight-optimal plan of `planner.optimal_plan` (it sees the future
  floor), replayed in the env;
- **causal**: `causal_policy` (defined here: training needs neither it nor the planner),
  which reads only the frame and its speed and states a prior about the unseen floor;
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

from .baselines import (TUNING_SEEDS, Policy, best_constant_speed, constant_policy,
                        greedy_policy, make_env, random_policy, rollout)
from .config import PatrolConfig
from .env import ENV_ID_V1, speed_to_action
from .evaluate import normalized_score
from .planner import DS, LEVELS_PER_STEP, optimal_plan, window_entropies
from .reward import gray, oracle_speed
from .storage import atomic_write_text

POLICIES = ("optimum", "causal", "greedy", "const", "random")
CODE_MODULES = ("baselines", "camera", "config", "env", "planner", "references", "reward",
                "world")
"""The modules whose source determines the references (the cache key hashes them)."""
_PACKAGE = Path(__file__).resolve().parent

CAUSAL_BAND = 16
"""Leading columns whose continuation the causal reference assumes, pixels (1 m)."""


def causal_policy(cfg: PatrolConfig, band: int = CAUSAL_BAND,
                  knows_direction: bool = False) -> Policy:
    """A planner that sees what a v1 agent sees, the frame and its own speed, and states a
    prior about the floor it cannot see: the crowd at the leading edge continues (the
    unseen floor repeats the leading `band` columns).

    From the frame so extended it predicts the oracle speed v*(d) of the frame d metres
    ahead (d = 0 .. w_fov, one column apart) and commands the fastest speed from which it
    can still brake to every v*(d) in time: min_d sqrt(v*(d)^2 + 2 a_max d).

    The frame does not show which way the robot drives. Unless `knows_direction` (then it
    reads `info["direction"]`, which the agent's observation does not carry), both edges
    lead: it takes the lower command of the two.
    """
    n = cfg.frame_size
    if not 1 <= band <= n:
        raise ValueError(f"band must be 1..frame_size ({n}) columns, got {band}")
    d = np.arange(n + 1) / cfg.px_per_m  # look-ahead distances, m

    def command(g):  # g: grey frame, travel to the right
        ahead = np.tile(g[:, n - band:], (1, -(-n // band)))[:, :n]
        e = window_entropies(np.concatenate([g, ahead], axis=1), n)
        v_star = oracle_speed(e, cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
        return float(np.min(np.sqrt(v_star ** 2 + 2 * cfg.a_max * d)))

    def act(obs, info):
        g = gray(obs["image"])
        if knows_direction:
            v_cmd = command(g if info["direction"] > 0 else g[:, ::-1])
        else:
            v_cmd = min(command(g), command(g[:, ::-1]))
        return np.array([speed_to_action(min(v_cmd, cfg.v_max), cfg)])
    return act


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
        atomic_write_text(Path(cache), json.dumps(entries, indent=1))
    return entries
