"""Score variants of the physical patrol's defaults on the development patrols.

The v1 defaults (`config.PHYSICAL_DEFAULTS`) were chosen with this script, on the three
training seeds and on development patrols only: Chapter 8's tuning patrols (seeds 90,000 to
90,004) and seeds 95,000 to 95,004 (validation seeds). The evaluation patrols (100,000 on)
are never used here. Each variant is one change from the defaults:

    make dev-scores VARIANTS="default ou gamma0.99"
    make dev-scores VARIANTS=all DEV_OUT=book/data/dev_scores.json   # chapter 9's record

trains the runs that are not in the run cache (`.cache/runs`, two at a time, about two
minutes each on two cores), prints each run's normalized score on the development patrols
(0: the best constant speed, 1: the hindsight optimum, as in Chapter 8) and the mean over the
seeds, and writes them, with the references and the digest of the training code, to `--out`
(`dev_scores.json`). `book/data/dev_scores.json` is the record of every variant that chapter 9
prints and checks. The Makefile target sets the pinned environment (threads, CPU code path)
that makes the runs those of the book. The references on these patrols join the book's cache,
`.cache/runs/references_v1.json` (about a minute the first time, once chapter 8 has run).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from patrolbook import baselines, references, runs, seeds, storage
from patrolbook.config import PatrolConfig, TrainConfig
from patrolbook.env import ENV_ID_V1
from patrolbook.evaluate import normalized_score

DEV_SEEDS = [*seeds.TUNING_SEEDS, *seeds.validation_seeds(5)]   # 90,000-90,004, 95,000-95,004
OU = dict(noise="ou", noise_sigma=0.2, noise_sigma_final=0.05, ou_theta=0.15)
VARIANTS = {
    "default": {},
    # Two earlier defaults, each reverted on its own: 8,000 steps with an update every step,
    # and the heads' trunk with constant learning rates and noise.
    "steps8k-every1": dict(total_steps=8_000, update_every=1),
    "trunk-constant-rates": dict(layer_norm=True, lr_final_fraction=1.0, noise_sigma_final=None),
    "trunk": dict(layer_norm=True),
    "constant-rates": dict(lr_final_fraction=1.0, noise_sigma_final=None),
    "decay-to-zero": dict(lr_final_fraction=0.0, noise_sigma_final=0.0),
    "ou": OU,
    "gamma0.95": dict(gamma=0.95),
    "gamma0.99": dict(gamma=0.99),
    "update-every-2": dict(update_every=2),
    "5-step": dict(n_step=5),
    "polyak0.995": dict(polyak=0.995),
    "batch128": dict(batch_size=128),
    "pre-tanh1e-4": dict(pre_tanh_penalty=1e-4),
    "pre-tanh0": dict(pre_tanh_penalty=0.0),
    "steps24k": dict(total_steps=24_000, buffer_capacity=24_000),
    "steps24k-every6": dict(total_steps=24_000, buffer_capacity=24_000, update_every=6),
    "sigma0.3": dict(noise_sigma=0.3),
    "lr5e-4": dict(lr_actor=5e-4, lr_critic=5e-4),
    "reward-scale20": dict(reward_scale=20.0),
    "hidden256": dict(hidden=256),
    "c2-64": dict(c2=64),
    "polyak0.98": dict(polyak=0.98),
    "learning-starts2000": dict(learning_starts=2_000),
    "bilinear": dict(bilinear_critic=True),
    "online": dict(deploy="online"),
    "two-encoders": dict(shared_encoder=False),
    "actor-lr1e-4": dict(lr_actor=1e-4),
    "actor-lr3e-4": dict(lr_actor=3e-4),
    "reward-scale5": dict(reward_scale=5.0),
}


def dev_score(actor, env, ref) -> float:
    actor.eval()
    ret = np.mean([baselines.rollout(env, baselines.actor_policy(actor), s).ret for s in DEV_SEEDS])
    return normalized_score(float(ret), ref["mean"]["const"], ref["mean"]["optimum"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("variants", nargs="+", choices=["all", *sorted(VARIANTS)],
                   help='names from VARIANTS, or "all"')
    p.add_argument("--seeds", default="0,1,2", help="training seeds, comma-separated")
    p.add_argument("--out", default="dev_scores.json")
    args = p.parse_args()
    train_seeds = [int(s) for s in args.seeds.split(",")]
    if "all" in args.variants:
        args.variants = list(VARIANTS)
    cfg = PatrolConfig()
    ref = references.physical_references(cfg, DEV_SEEDS, cache=runs.cache_dir() / "references_v1.json")
    tcfg = TrainConfig.for_env(ENV_ID_V1)
    keys = [(v, s) for v in args.variants for s in train_seeds]
    trained = runs.train_many([tcfg.replace(seed=s, **VARIANTS[v]) for v, s in keys], cfg)
    env = baselines.make_env(cfg, ENV_ID_V1)
    scores = {f"{v}/{s}": dev_score(r.actor, env, ref) for (v, s), r in zip(keys, trained)}
    print(f"development patrols: greedy {ref['normalized']['greedy']:.3f}, "
          f"causal {ref['normalized']['causal']:.3f}")
    for v in args.variants:
        row = [scores[f"{v}/{s}"] for s in train_seeds]
        print(f"{v:<22}" + " / ".join(f"{x:.3f}" for x in row) + f"   mean {np.mean(row):.3f}")
    record = {"training_source": storage.source_digest(runs.TRAINING_MODULES),
              "dev_seeds": DEV_SEEDS, "references": ref["normalized"], "seeds": train_seeds,
              "variants": {v: {"changes": VARIANTS[v], "scores": [scores[f"{v}/{s}"] for s in train_seeds]}
                           for v in args.variants}}
    with open(args.out, "w") as f:
        json.dump(record, f, indent=1)
        f.write("\n")


if __name__ == "__main__":
    main()
