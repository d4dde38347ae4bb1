"""Command line: ``python -m patrolbook {train,evaluate,...}``.

    python -m patrolbook train --seed 0 --out runs/seed0
    python -m patrolbook evaluate runs/seed0 --episodes 10 --seed 100000
    python -m patrolbook train --env patrolbook/PatrolAisle-v1 --seed 0 --out runs/v1-seed0

``train --env`` picks that patrol's defaults (``TrainConfig.for_env``); ``evaluate`` reads
the patrol from the checkpoint and scores the run against that patrol's references.

``train`` prints one JSON line on stdout when done (the progress bar goes to stderr);
``evaluate`` prints one JSON object on stdout. Argument errors print usage and exit 2;
other errors print one line on stderr and exit 1 (output paths are checked before any
work); Ctrl-C prints one line saying what was kept and exits 130. ``train --out DIR``
refuses a DIR that holds a run unless ``--overwrite``.

Adding a subcommand without editing this file
---------------------------------------------
A module listed in ``PLUGIN_MODULES`` may define ``register_cli(subparsers)``. It adds
its parser with ``subparsers.add_parser(name, ...)`` and sets
``parser.set_defaults(func=run)`` where ``run(args) -> int`` is the exit code. Modules
that are absent or define no hook are skipped. (``explain`` lives in
``patrolbook.explain``.)
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys

from patrolbook import ENV_ID, ENV_ID_V1

PLUGIN_MODULES = ("patrolbook.explain", "patrolbook.gradcam")


def _train_config(args):
    from patrolbook.train import TrainConfig

    overrides = dict(args.set or [])
    if len(overrides) < len(args.set or []):
        names = [name for name, _ in args.set]
        twice = next(n for n in names if names.count(n) > 1)
        raise ValueError(f"--set {twice}=... is given twice")
    if "env_id" in overrides:
        raise ValueError("the patrol is chosen with --env, not --set env_id=...")
    for flag, name, value in (("--seed", "seed", args.seed),
                              ("--total-steps", "total_steps", args.total_steps)):
        if name in overrides and value is not None:
            raise ValueError(f"{name} is set twice: by {flag} and by --set {name}=...")
        if value is not None:
            overrides[name] = value
    return TrainConfig.for_env(args.env, **overrides)


def _cmd_train(args) -> int:
    from patrolbook.config import PatrolConfig
    from patrolbook.train import check_run_length, holds_run, train

    try:
        cfg = _train_config(args)
        check_run_length(cfg, PatrolConfig())
    except ValueError as e:  # FieldTypeError included
        raise SystemExit(f"patrolbook train: error: {e}") from None
    replacing = holds_run(args.out) if os.path.isdir(args.out) else False
    try:
        res = train(cfg, PatrolConfig(), out_dir=args.out, progress=not args.no_progress,
                    overwrite=args.overwrite)
    except KeyboardInterrupt:
        print(f"patrolbook train: interrupted; {_kept(args.out, replacing)}", file=sys.stderr)
        return 130
    t = res.timing
    print(json.dumps({
        "checkpoint": str(res.checkpoint), "seed": cfg.seed, "env_steps": t["env_steps"],
        "updates": t["updates"], "wall_s": round(t["total"], 1),
        "val_return": res.val_returns[-1] if res.val_returns else None,
    }))
    return 0


def _kept(out: str, replacing: bool) -> str:
    """What an interrupted `train --out out` leaves behind, in words."""
    from patrolbook.checkpoint import CheckpointError, load_checkpoint

    if replacing:
        return f"{out} still holds the previous run (the unfinished replacement was discarded)"
    try:
        _, cfg, _, step = load_checkpoint(out)
    except CheckpointError:
        return "nothing was kept (no checkpoint had been written yet)"
    return (f"kept the checkpoint at step {step:,} of {cfg.total_steps:,} in {out} "
            f"(an unfinished run: evaluate and explain will say so)")


def _cmd_evaluate(args) -> int:
    from pathlib import Path

    from patrolbook.evaluate import (compute_baselines, eval_seeds, evaluate_actor,
                                     load_scored_run, read_baselines, write_baselines)
    from patrolbook.storage import check_output_file

    try:
        seeds = eval_seeds(args.episodes, args.seed)
    except ValueError as e:
        raise SystemExit(f"patrolbook evaluate: error: {e}") from None
    run_dir = Path(args.dir) if Path(args.dir).is_dir() else Path(args.dir).parent
    ac, cfg, env_cfg, step, finished = load_scored_run(args.dir, "evaluate")
    physical = cfg.env_id == ENV_ID_V1
    default = "references_v1.json" if physical else "baselines.json"
    cache = Path(args.baselines_cache) if args.baselines_cache else run_dir / default
    check_output_file(cache, "--baselines-cache")
    head = {"checkpoint": str(args.dir), "env_id": cfg.env_id, "train_seed": cfg.seed,
            "step": step, "finished": finished}
    if physical:  # the references write each finished seed to the cache as they go
        from patrolbook.references import evaluate_physical
        print(json.dumps({**head, **evaluate_physical(ac.actor, env_cfg, seeds, cache)}),
              flush=True)
        return 0
    base = read_baselines(cache, env_cfg, seeds)
    fresh = base is None
    if fresh:
        base = compute_baselines(env_cfg, seeds)
    result = evaluate_actor(ac.actor, env_cfg, seeds, baselines=base)
    print(json.dumps({**head, **result}), flush=True)
    if fresh:  # a side file: written after the result is out
        write_baselines(cache, env_cfg, seeds, base)
    return 0


def _int_at_least(low: int, what: str):
    def parse(s: str) -> int:
        try:
            v = int(s)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected an integer, got {s!r}") from None
        if v < low:
            raise argparse.ArgumentTypeError(f"expected a {what} integer, got {v}")
        return v
    return parse


_positive_int = _int_at_least(1, "positive")
_nonneg_int = _int_at_least(0, "non-negative")


def _assignment(s: str) -> tuple[str, object]:
    name, sep, raw = s.partition("=")
    if not sep or not name:
        raise argparse.ArgumentTypeError(f"expected FIELD=VALUE, got {s!r}")
    try:
        value = json.loads(raw)
    except ValueError:
        value = raw
    return name.strip(), value


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="python -m patrolbook",
                                     description="patrolbook: DDPG patrol-speed control.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("train", help="train a DDPG agent and write a checkpoint")
    p.add_argument("--seed", type=_nonneg_int, required=True, help="training seed (0..89)")
    p.add_argument("--env", default=ENV_ID, choices=(ENV_ID, ENV_ID_V1),
                   help=f"the patrol to train on, with its defaults (default: {ENV_ID})")
    p.add_argument("--out", required=True,
                   help="output directory (checkpoint.pt, curve.csv); if it already holds a "
                        "run, train refuses unless --overwrite; other files are not touched")
    p.add_argument("--total-steps", type=_positive_int, default=None,
                   help="override TrainConfig.total_steps")
    p.add_argument("--set", type=_assignment, action="append", metavar="FIELD=VALUE",
                   help="override a TrainConfig field (VALUE parsed as JSON, else a string); "
                        "repeatable, e.g. --set gamma=0.9 --set noise=gaussian")
    p.add_argument("--overwrite", action="store_true",
                   help="replace a run already in --out (the new one is swapped in only "
                        "when complete)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")
    p.set_defaults(func=_cmd_train)

    p = sub.add_parser("evaluate", help="evaluate a checkpoint against the baselines")
    p.add_argument("dir", help="run directory (or checkpoint file) written by train")
    p.add_argument("--episodes", type=_positive_int, default=10)
    p.add_argument("--seed", type=_nonneg_int, default=100_000,
                   help="first evaluation seed (>= 100000)")
    p.add_argument("--baselines-cache", default=None, metavar="JSON",
                   help="cache of the baselines' returns (default: DIR/baselines.json, "
                        "DIR/references_v1.json for a physical-patrol run); share one "
                        "between runs of the same env config")
    p.set_defaults(func=_cmd_evaluate)

    for name in PLUGIN_MODULES:
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        hook = getattr(module, "register_cli", None)
        if callable(hook):
            hook(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Run one command. An OSError (a path that cannot be read or written) and Ctrl-C end
    it with one line on stderr: exit status 1 and 130."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except OSError as e:
        print(f"patrolbook {args.command}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print(f"patrolbook {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
