"""The evaluation protocol: agent vs oracle, best constant speed and random actions.

    normalized score = (R_agent - R_const) / (R_oracle - R_const)

with R the mean undiscounted episode return over evaluation seeds (>= 100,000, never
seen in training or tuning), R_oracle the per-frame optimum of ``baselines.oracle_policy``
(1) and R_const the best constant speed chosen on the tuning seeds
(``baselines.TUNING_SEEDS``, below 100,000: 0). The baselines depend only on the
environment config and the seeds, so :func:`baselines_for` caches them in a JSON file
(the constant-speed grid search alone is 180 episodes at the defaults).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import numpy as np

from patrolbook.baselines import (actor_policy, best_constant_speed, constant_policy, make_env, mean_return,
                                  oracle_policy, random_policy, rollout)
from patrolbook.config import PatrolConfig
from patrolbook.seeds import EVAL_SEED0, TUNING_SEEDS, check_eval_seeds, eval_seeds
from patrolbook.storage import atomic_write_text, source_digest

__all__ = ["EVAL_SEED0", "eval_seeds", "check_eval_seeds", "normalized_score",
           "baselines_for", "read_baselines", "write_baselines", "compute_baselines",
           "evaluate_actor", "load_scored_run"]


def normalized_score(r_agent: float, r_const: float, r_oracle: float) -> float:
    """0 at the best constant speed, 1 at the oracle."""
    if not r_oracle > r_const:
        raise ValueError(f"oracle return ({r_oracle}) must exceed the best constant's "
                         f"({r_const}) for a normalized score")
    return (r_agent - r_const) / (r_oracle - r_const)


def baselines_for(cfg: PatrolConfig, seeds, cache: str | os.PathLike | None = None) -> dict:
    """Mean returns of oracle, best constant speed and random on ``seeds`` (cached).

    The cache is a JSON list of entries keyed by the code (`BASELINE_MODULES`), the env
    config and the seeds; it is rewritten atomically. A cache that is not such a list is
    reported on stderr and rebuilt. Returns dict(oracle, const, const_speed, random).
    """
    seeds = check_eval_seeds(seeds)
    value = read_baselines(cache, cfg, seeds) if cache is not None else None
    if value is None:
        value = compute_baselines(cfg, seeds)
        if cache is not None:
            write_baselines(cache, cfg, seeds, value)
    return value


BASELINE_MODULES = ("baselines", "camera", "config", "env", "evaluate", "parallel", "reward", "seeds",
                    "world")
"""The modules whose code determines the baselines (the cache key hashes them)."""


def cache_key(cfg: PatrolConfig, seeds) -> dict:
    """What the baselines of `cfg` on `seeds` depend on: code, config, seeds, tuning seeds."""
    return {"code": source_digest(BASELINE_MODULES),
            "env_config": json.loads(json.dumps(cfg.to_dict())), "seeds": list(seeds),
            "tuning_seeds": list(TUNING_SEEDS)}


BASELINE_FIELDS = ("oracle", "const", "const_speed", "random")


def _read_entries(cache: Path, report: bool = True) -> list[dict]:
    """The valid cache's entries; [] if it does not exist or is invalid (reported)."""
    if not cache.exists():
        return []
    try:
        entries = json.loads(cache.read_text())
        if not isinstance(entries, list):
            raise ValueError(f"a JSON {type(entries).__name__}, not a list")
        for e in entries:
            if not (isinstance(e, dict) and isinstance(e.get("key"), dict)
                    and isinstance(e.get("value"), dict)
                    and all(isinstance(e["value"].get(k), (int, float)) for k in BASELINE_FIELDS)):
                raise ValueError(f"entries must be {{key: {{...}}, value: {{"
                                 f"{', '.join(BASELINE_FIELDS)}: numbers}}}}")
    except (OSError, ValueError) as e:
        if report:
            print(f"patrolbook: baselines cache {cache} is invalid ({e}); rebuilding it",
                  file=sys.stderr)
        return []
    return entries


def read_baselines(cache: str | os.PathLike, cfg: PatrolConfig, seeds) -> dict | None:
    """The cached baselines of `cfg` on `seeds`, or None."""
    key = cache_key(cfg, seeds)
    return next((e["value"] for e in _read_entries(Path(cache)) if e["key"] == key), None)


def write_baselines(cache: str | os.PathLike, cfg: PatrolConfig, seeds, value: dict) -> None:
    key = cache_key(cfg, seeds)
    entries = [e for e in _read_entries(Path(cache), report=False) if e["key"] != key]
    atomic_write_text(Path(cache), json.dumps(entries + [{"key": key, "value": value}], indent=1))


def compute_baselines(cfg: PatrolConfig, seeds) -> dict:
    seeds = check_eval_seeds(seeds)
    env = make_env(cfg)
    v_const, _, _ = best_constant_speed(cfg)
    return {
        "oracle": mean_return(env, oracle_policy(cfg), seeds),
        "const": mean_return(env, constant_policy(v_const, cfg), seeds),
        "const_speed": v_const,
        "random": float(np.mean([rollout(env, random_policy(s), s).ret for s in seeds])),
    }


def evaluate_actor(actor, cfg: PatrolConfig, seeds, cache: str | os.PathLike | None = None,
                   baselines: dict | None = None) -> dict:
    """Mean returns of the noise-free actor and the baselines, and the normalized score.
    `baselines`, if given, are used instead of ``baselines_for(cfg, seeds, cache)``."""
    seeds = check_eval_seeds(seeds)
    env = make_env(cfg)
    actor.eval()
    r_agent = mean_return(env, actor_policy(actor), seeds)
    base = baselines if baselines is not None else baselines_for(cfg, seeds, cache)
    return {
        "episodes": len(seeds),
        "seeds": [seeds[0], seeds[-1]],
        "agent": r_agent,
        "oracle": base["oracle"],
        "best_constant": base["const"],
        "best_constant_speed": base["const_speed"],
        "random": base["random"],
        "normalized_score": normalized_score(r_agent, base["const"], base["oracle"]),
    }


def load_scored_run(path, command: str):
    """``load_checkpoint(path)`` for a command that scores a run: an unusable checkpoint
    exits with one line; an unfinished run is reported on stderr. Returns
    (ActorCritic, TrainConfig, PatrolConfig, step, finished)."""
    from patrolbook.checkpoint import CheckpointError, load_checkpoint
    try:
        ac, cfg, env_cfg, step = load_checkpoint(path)
    except CheckpointError as e:
        raise SystemExit(f"patrolbook {command}: error: {e}") from None
    finished = step >= cfg.total_steps
    if not finished:
        print(f"patrolbook {command}: warning: {path} holds an unfinished run (checkpoint at "
              f"step {step:,} of {cfg.total_steps:,})", file=sys.stderr)
    return ac, cfg, env_cfg, step, finished
