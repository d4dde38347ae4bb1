"""A shared on-disk cache of training runs, so that several chapters can use one agent.

`train_cached(cfg)` trains a DDPG run, or loads it if the same run was trained before.
A run is keyed by everything that determines its weights bit for bit:

- the code of every library module that training runs (`TRAINING_MODULES`; a change
  there is a new run, a change to Grad-CAM or plotting code is not, and neither is an
  edit of docstrings or comments: `storage.code_text`);
- the `TrainConfig` and the `PatrolConfig`;
- torch's version, its CPU code path and the kind of CPU (`repro.cpu_kind`; the
  thread count is `cfg.threads`).

A cache hit prints what training prints, so a chapter's output is the same either way:
the progress bar (its final state; nbval blanks its volatile rates) and nothing else.
Runs are written to a temporary folder first and renamed into place when complete, so an
interrupted run never leaves a half-written entry; the temporary folder is removed on
any exit Python handles, and the next call removes those a killed process left. Each
entry records the SHA-256 of its files (`digests.json`), checked on every hit: a damaged
entry is moved aside (reported on stderr) and trained again. `make clean` empties the
cache.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

import torch

from . import repro
from .config import PatrolConfig
from .nets import ActorCritic
from .parallel import pool_map
from .storage import atomic_write_text, file_digest, remove_stale, source_digest
from .checkpoint import load_checkpoint
from .train import RUN_FILES, TrainConfig, train

PACKAGE_DIR = Path(__file__).resolve().parent
TRAINING_MODULES = ("baselines", "camera", "checkpoint", "config", "ddpg", "env", "nets", "parallel",
                    "reward", "seeds", "storage", "train", "world")
"""The modules `train` imports, directly or not (a test checks the list is complete)."""


def cache_dir() -> Path:
    """`$PATROLBOOK_CACHE`, else `.cache/runs` at the top of the repository."""
    env = os.environ.get("PATROLBOOK_CACHE")
    return Path(env) if env else PACKAGE_DIR.parent / ".cache" / "runs"


def run_key(cfg: TrainConfig, env_cfg: PatrolConfig) -> str:
    h = hashlib.sha256(source_digest(TRAINING_MODULES).encode())
    h.update(json.dumps([cfg.to_dict(), env_cfg.to_dict()], sort_keys=True).encode())
    # the thread count that shapes the weights is cfg.threads, already in the config
    h.update(f"{torch.__version__} {torch.backends.cpu.get_cpu_capability()}".encode())
    # the same code path on another kind of CPU trains different weights (README)
    h.update(json.dumps(repro.cpu_kind(), sort_keys=True).encode())
    return h.hexdigest()[:16]


@dataclass
class Run:
    ac: ActorCritic
    cfg: TrainConfig
    env_cfg: PatrolConfig
    curve: list[dict]
    dir: Path
    trained: bool
    """True if this call trained the run, False if it came from the cache."""

    @property
    def actor(self):
        return self.ac.actor


def train_cached(cfg: TrainConfig = TrainConfig(), env_cfg: PatrolConfig | None = None,
                 progress: bool = True) -> Run:
    """Train `cfg` on `env_cfg`, or load the identical run from the cache."""
    env_cfg = env_cfg or PatrolConfig()
    final = cache_dir() / f"seed{cfg.seed}-{run_key(cfg, env_cfg)}"
    remove_stale(final.parent, _TMP)
    damage = entry_damage(final) if final.exists() else None
    if damage:
        aside = _move_aside(final)
        print(f"patrolbook: cached run {final} is damaged ({damage}); moved it to "
              f"{aside.name} and training it again", file=sys.stderr)
    trained = not final.exists()
    if trained:
        _train_entry(final, cfg, env_cfg, progress)
    elif progress:
        _replay_progress(cfg, read_curve(final / "curve.csv"))
    ac, cfg_loaded, env_loaded, _ = load_checkpoint(final, cfg, env_cfg)
    return Run(ac, cfg_loaded, env_loaded, read_curve(final / "curve.csv"), final, trained)


def train_many(cfgs, env_cfg: PatrolConfig | None = None, workers: int = 2) -> list[Run]:
    """`train_cached` for each config, the runs not in the cache trained `workers` at a time
    in spawned processes (`parallel.pool_map`: a single run, or `workers` < 2, here). A
    run's weights depend only on its config (the thread count is `cfg.threads`), so they are
    the same as `train_cached`'s. No progress is shown, so the output is the same whether
    the runs were trained or read from the cache. The workers are spawned: call it from a
    notebook or a script file (a script piped to `python -` cannot be re-imported by them)."""
    cfgs = list(cfgs)
    env_cfg = env_cfg or PatrolConfig()
    missing = [c for c in cfgs if _needs_training(c, env_cfg)]
    list(pool_map(_train_quietly, [(c, env_cfg) for c in missing], workers))  # one: trained here
    return [train_cached(c, env_cfg, progress=False) for c in cfgs]


def _needs_training(cfg: TrainConfig, env_cfg: PatrolConfig) -> bool:
    final = cache_dir() / f"seed{cfg.seed}-{run_key(cfg, env_cfg)}"
    return not final.exists() or entry_damage(final) is not None


def _train_quietly(cfg: TrainConfig, env_cfg: PatrolConfig) -> None:
    train_cached(cfg, env_cfg, progress=False)


_TMP = r"seed\d+-[0-9a-f]{16}\.tmp(\d+)"  # an entry in training; group 1: its pid
DIGESTS = "digests.json"


def _train_entry(final: Path, cfg: TrainConfig, env_cfg: PatrolConfig, progress: bool) -> None:
    tmp = final.with_name(final.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        train(cfg, env_cfg, out_dir=tmp, progress=progress)
        digests = {name: file_digest(tmp / name) for name in RUN_FILES}
        atomic_write_text(tmp / DIGESTS, json.dumps(digests, indent=1))
        try:
            os.replace(tmp, final)
        except OSError:  # another process finished the same run first: keep theirs
            if entry_damage(final) is not None:
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def entry_damage(entry: Path) -> str | None:
    """What is wrong with a cache entry (a missing file, a digest that does not match),
    or None if every file is as it was written."""
    try:
        digests = json.loads((entry / DIGESTS).read_text())
    except (OSError, ValueError):
        return f"no readable {DIGESTS}"
    if not isinstance(digests, dict) or set(digests) != set(RUN_FILES):
        return f"{DIGESTS} does not list {', '.join(RUN_FILES)}"
    for name, want in digests.items():
        try:
            if file_digest(entry / name) != want:
                return f"{name} has changed since it was written"
        except OSError as e:
            return f"{name}: {e.strerror or e}"
    return None


def _move_aside(entry: Path) -> Path:
    k = 1
    while entry.with_name(f"{entry.name}.damaged{k}").exists():
        k += 1
    aside = entry.with_name(f"{entry.name}.damaged{k}")
    os.replace(entry, aside)
    return aside


def read_curve(path: Path) -> list[dict]:
    """The learning curve written by `train`: one dict per episode and per validation."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    for row in rows:
        for k in ("step", "episode"):
            row[k] = int(row[k])
        for k in ("ret", "loss_q", "loss_pi"):
            row[k] = float(row[k])
    return rows


def _replay_progress(cfg: TrainConfig, curve: list[dict]) -> None:
    """The progress bar's final state as training leaves it on stderr, postfix included
    (the last training and validation returns, and the losses of the last row)."""
    from tqdm import tqdm

    def last_ret(kind):
        rets = [row["ret"] for row in curve if row["kind"] == kind]
        return f"{rets[-1]:.3f}" if rets else "-"

    bar = tqdm(total=cfg.total_steps, desc="train", unit="step", file=sys.stderr)
    bar.update(cfg.total_steps)
    if curve and curve[-1]["step"] == cfg.total_steps:
        bar.set_postfix(ret=last_ret("train"), val=last_ret("val"),
                        loss_q=f"{curve[-1]['loss_q']:.3g}", loss_pi=f"{curve[-1]['loss_pi']:.3g}",
                        refresh=False)
    bar.close()
