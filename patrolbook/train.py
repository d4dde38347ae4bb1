"""DDPG training on the patrol environment: one loop, readable top to bottom.

``train(TrainConfig(...))`` builds the networks, the replay buffer and the noise, and runs
the loop of Spinning Up's DDPG pseudocode with the small tested functions of
``patrolbook.ddpg``. Given ``out_dir`` it writes

* ``checkpoint.pt``: weights, the ``TrainConfig`` and the env's ``PatrolConfig`` as plain
  dicts, written atomically by ``patrolbook.checkpoint`` (whose ``load_checkpoint`` reads it
  back with ``torch.load(weights_only=True)``);
* ``curve.csv``: one row per finished training episode and per validation, with no
  wall-clock columns, so a re-run with the same seed writes the same file.

Seeds come from ``patrolbook.seeds``: training episodes ``seeds.train_seed``, validation
``seeds.validation_seeds``; evaluation seeds are never used here.
"""

from __future__ import annotations

import csv
import io
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from patrolbook.baselines import actor_policy, rollout
from patrolbook.checkpoint import save_checkpoint
from patrolbook.config import PatrolConfig, TrainConfig
from patrolbook.ddpg import (GaussianNoise, NStepReturns, OUNoise, ReplayBuffer, actor_loss,
                             critic_loss, explore, make_target, soft_update)
from patrolbook.nets import Actor, ActorCritic, as_batch, build_actor_critic
from patrolbook.seeds import EPISODES_PER_TRAIN_SEED, train_seed, validation_seeds
from patrolbook.storage import atomic_write_text, check_output_dir, remove_stale

__all__ = ["TrainConfig", "TrainResult", "train", "update", "make_optimizers", "holds_run",
           "RUN_FILES", "build_actor_critic"]

@dataclass
class TrainResult:
    ac: ActorCritic
    curve: list[dict]
    timing: dict
    """``total``: wall seconds of the run; ``env_steps`` and ``updates``: counts."""
    checkpoint: Path | None = None
    val_returns: list[float] = field(default_factory=list)


# ---------------------------------------------------------------------------- pieces
def make_noise(cfg: TrainConfig, rng: np.random.Generator):
    if cfg.noise == "ou":
        return OUNoise(1, theta=cfg.ou_theta, sigma=cfg.noise_sigma, dt=cfg.ou_dt, rng=rng)
    return GaussianNoise(1, sigma=cfg.noise_sigma, rng=rng)


def learning_progress(cfg: TrainConfig, t: int) -> float:
    """Share of the learning phase done at step t: 0 at learning_starts, towards 1 at the end."""
    return (t - cfg.learning_starts) / (cfg.total_steps - cfg.learning_starts)


def noise_sigma(cfg: TrainConfig, t: int) -> float:
    """Exploration sigma at step t >= learning_starts: ``noise_sigma``, or linear from it to
    ``noise_sigma_final``."""
    if cfg.noise_sigma_final is None:
        return cfg.noise_sigma
    return cfg.noise_sigma + (cfg.noise_sigma_final - cfg.noise_sigma) * learning_progress(cfg, t)


def lr_factor(cfg: TrainConfig, t: int) -> float:
    """Learning-rate multiplier at step t: 1 at learning_starts, linear to
    ``lr_final_fraction``."""
    return 1.0 - (1.0 - cfg.lr_final_fraction) * learning_progress(cfg, t)


def validate(env: gym.Env, actor: Actor, seeds) -> float:
    return float(np.mean([rollout(env, actor_policy(actor), s).ret for s in seeds]))


# ---------------------------------------------------------------------------- loop
RUN_FILES = ("curve.csv", "checkpoint.pt")
"""The files of a run, in the order they are written and swapped in. Other files in a
run folder (an evaluation's baselines cache, say) are not part of the run."""
_STAGING = r"\.staging-(\d+)"  # a replacement being trained, inside the old run's folder


def holds_run(out_dir: str | os.PathLike) -> bool:
    return any((Path(out_dir) / name).exists() for name in RUN_FILES)


def train(cfg: TrainConfig = TrainConfig(), env_cfg: PatrolConfig | None = None,
          out_dir: str | os.PathLike | None = None, progress: bool = True,
          overwrite: bool = False) -> TrainResult:
    """Run DDPG with `cfg` on `env_cfg`. torch's thread count and determinism flag are
    set for the run and restored afterwards, so the caller's settings survive it.

    `out_dir` is checked before any work (an OSError if it cannot be a writable folder).
    If it holds no run, the run is written there as it goes: a checkpoint with its step at
    each validation, so an interrupted run keeps its last one, marked unfinished (step <
    total_steps). If it holds a run: FileExistsError, unless `overwrite`; then the new run
    is staged in a folder inside it and swapped in only when complete, so the old run is
    never replaced by a partial one. Other files in `out_dir` are never touched, except the
    staging folders of killed runs, which are removed.
    """
    env_cfg = env_cfg or PatrolConfig()
    check_run_length(cfg, env_cfg)
    write_dir = _write_dir(Path(out_dir), overwrite) if out_dir is not None else None
    staged = write_dir is not None and write_dir != Path(out_dir)
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    # The first call imports torch._inductor, which takes a while. Made here, before the bar
    # shows, so a Ctrl-C in the run never interrupts that import and breaks the restore below.
    torch.use_deterministic_algorithms(deterministic)
    bar = _progress(cfg.total_steps, progress)
    t_start = time.perf_counter()
    try:
        res = _train(cfg, env_cfg, write_dir, bar)
        res.timing["total"] = time.perf_counter() - t_start
        if staged:
            for name in RUN_FILES:
                os.replace(write_dir / name, Path(out_dir) / name)
            res.checkpoint = Path(out_dir) / "checkpoint.pt"
        return res
    finally:
        if bar is not None:  # also when interrupted: the bar's line ends before any message
            bar.close()
        torch.set_num_threads(threads)
        torch.use_deterministic_algorithms(deterministic)
        if staged:
            shutil.rmtree(write_dir, ignore_errors=True)


def check_run_length(cfg: TrainConfig, env_cfg: PatrolConfig) -> None:
    """ValueError if the run would play more patrols than its seed owns (`seeds`)."""
    episodes = -(-cfg.total_steps // env_cfg.horizon)  # truncated at the horizon, never terminated
    if episodes > EPISODES_PER_TRAIN_SEED:
        raise ValueError(f"TrainConfig.total_steps = {cfg.total_steps} needs more than the "
                         f"{EPISODES_PER_TRAIN_SEED} patrols a run seed owns (episodes of "
                         f"{env_cfg.horizon} steps)")


def _write_dir(out: Path, overwrite: bool) -> Path:
    """`out`, or a staging folder inside it if it holds a run that may be replaced."""
    check_output_dir(out, "out_dir")
    remove_stale(out, _STAGING)  # left by a replacement that was killed
    if not holds_run(out):
        return out
    if not overwrite:
        found = ", ".join(n for n in RUN_FILES if (out / n).exists())
        raise FileExistsError(f"{out} already holds a run ({found}); replace it with "
                              f"overwrite=True (command line: --overwrite)")
    return out / f".staging-{os.getpid()}"


def _train(cfg: TrainConfig, env_cfg: PatrolConfig, out_dir, bar) -> TrainResult:
    # --- reproducibility: seeds, threads, deterministic kernels
    torch.manual_seed(cfg.seed)
    torch.set_num_threads(cfg.threads)
    torch.use_deterministic_algorithms(True)
    rng = np.random.default_rng(cfg.seed)

    # --- environment, networks and their targets, optimizers, buffer, noise
    env, val_env = gym.make(cfg.env_id, config=env_cfg), gym.make(cfg.env_id, config=env_cfg)
    ac = build_actor_critic(cfg)
    actor = ac.actor
    targ = make_target(ac)
    opt_q, opt_pi = make_optimizers(cfg, ac)
    buf = ReplayBuffer(env.observation_space, cfg.buffer_capacity, act_dim=1)
    window = NStepReturns(cfg.n_step, cfg.gamma)
    noise = make_noise(cfg, rng)
    val_seeds = validation_seeds(cfg.val_episodes)

    curve: list[dict] = []
    val_returns: list[float] = []
    episode, ep_ret, updates = 0, 0.0, 0
    loss_q_val = loss_pi_val = float("nan")

    obs, info = env.reset(seed=train_seed(cfg.seed, episode))
    for t in range(cfg.total_steps):
        # 1. act: random before learning_starts, then a = clip(mu(s) + eps, -1, 1)
        if t < cfg.learning_starts:
            a = rng.uniform(-1.0, 1.0, size=1).astype(np.float32)
        else:
            noise.sigma = noise_sigma(cfg, t)
            with torch.no_grad():
                a = explore(actor(as_batch(obs)).numpy()[0], noise())
        # 2. step the environment
        obs2, r, terminated, truncated, info = env.step(a)
        # 3. store (s, a, r, s', d), r summed over n steps; d = terminated only
        for transition in window.push(obs, a, r, obs2, terminated, truncated):
            buf.add(*transition)
        obs, ep_ret = obs2, ep_ret + r

        if terminated or truncated:
            curve.append(dict(step=t + 1, episode=episode, kind="train", ret=ep_ret,
                              loss_q=loss_q_val, loss_pi=loss_pi_val))
            episode += 1
            ep_ret = 0.0
            noise.reset()
            if t + 1 < cfg.total_steps:  # no patrol is opened that would not be played
                obs, info = env.reset(seed=train_seed(cfg.seed, episode))

        # 4. learn: update_every steps, updates_per_round gradient updates
        if t >= cfg.learning_starts and (t + 1) % cfg.update_every == 0:
            f = lr_factor(cfg, t)
            _set_lr(opt_q, cfg.lr_critic * f)
            _set_lr(opt_pi, cfg.lr_actor * f)
            for _ in range(cfg.updates_per_round):
                batch = buf.sample(cfg.batch_size, rng)
                loss_q_val, loss_pi_val = update(cfg, ac, targ, (opt_q, opt_pi), batch)
                updates += 1

        # 5. validate without noise, every val_every steps and at the end
        last = t + 1 == cfg.total_steps
        if cfg.val_episodes and ((cfg.val_every and (t + 1) % cfg.val_every == 0) or last):
            val_returns.append(validate(val_env, actor, val_seeds))
            curve.append(dict(step=t + 1, episode=episode, kind="val", ret=val_returns[-1],
                              loss_q=loss_q_val, loss_pi=loss_pi_val))
            if out_dir is not None:  # an interrupted run keeps its last good checkpoint
                _write_run(Path(out_dir), ac, targ, cfg, env_cfg, t + 1, curve)
        if bar is not None:
            _show(bar, t, last, curve, loss_q_val, loss_pi_val)
    if bar is not None:
        bar.close()

    ckpt = None
    if out_dir is not None:
        ckpt = _write_run(Path(out_dir), ac, targ, cfg, env_cfg, cfg.total_steps, curve)
    if cfg.deploy == "target":
        ac.load_state_dict(targ.state_dict())
    return TrainResult(ac=ac, curve=curve, checkpoint=ckpt, val_returns=val_returns,
                       timing=dict(env_steps=cfg.total_steps, updates=updates))


def update(cfg: TrainConfig, ac: ActorCritic, targ: ActorCritic, opts, batch) -> tuple[float, float]:
    """One DDPG gradient update on ``batch``: the critic, then the actor, then the targets.

    ``opts`` is (critic optimizer, actor optimizer); returns (critic loss, actor loss)."""
    opt_q, opt_pi = opts
    # critic: min mean (Q(s,a) - backup)^2
    loss_q, q_info = critic_loss(ac.critic, targ.actor, targ.critic, batch,
                                 gamma=cfg.gamma ** cfg.n_step, reward_scale=cfg.reward_scale)
    opt_q.zero_grad(set_to_none=True)
    loss_q.backward()
    opt_q.step()
    # actor: max mean Q(s, mu(s)) (critic features of s reused, detached)
    loss_pi, _ = actor_loss(ac.actor, ac.critic, batch.obs, cfg.pre_tanh_penalty,
                            critic_features=q_info["features"])
    opt_pi.zero_grad(set_to_none=True)
    loss_pi.backward()
    opt_pi.step()
    # targets: theta_targ <- polyak theta_targ + (1 - polyak) theta
    soft_update(targ, ac, cfg.polyak)
    return float(loss_q.detach()), float(loss_pi.detach())


def make_optimizers(cfg: TrainConfig, ac: ActorCritic):
    """Adam for the critic (with a shared encoder: the critic's loss trains it) and for the
    actor's own layers."""
    actor = ac.actor
    actor_params = (list(actor.trunk.parameters()) + list(actor.head.parameters())
                    if cfg.shared_encoder else list(actor.parameters()))
    return (torch.optim.Adam(ac.critic.parameters(), lr=cfg.lr_critic),
            torch.optim.Adam(actor_params, lr=cfg.lr_actor))


def _set_lr(opt: torch.optim.Optimizer, lr: float) -> None:
    for g in opt.param_groups:
        g["lr"] = lr


def _write_run(out: Path, ac, targ, cfg, env_cfg, step: int, curve) -> Path:
    """Learning curve, then checkpoint, each written atomically: a checkpoint of the last
    step implies the whole curve is on disk."""
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "curve.csv", _curve_csv(curve))
    return save_checkpoint(out / "checkpoint.pt", ac, cfg, env_cfg, step=step, target=targ)


def _last(curve, kind):
    for row in reversed(curve):
        if row["kind"] == kind:
            return f"{row['ret']:.3f}"
    return "-"


def _show(bar, t: int, last: bool, curve, loss_q: float, loss_pi: float) -> None:
    """Advance the bar one step; refresh its postfix every 100 steps and at the end."""
    bar.update(1)
    if (t + 1) % 100 == 0 or last:
        bar.set_postfix(ret=_last(curve, "train"), val=_last(curve, "val"),
                        loss_q=f"{loss_q:.3g}", loss_pi=f"{loss_pi:.3g}", refresh=False)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm  # plain text on stderr: a notebook widget would not reproduce
    return tqdm(total=total, desc="train", unit="step", file=sys.stderr,
                mininterval=1.0, dynamic_ncols=True)


CURVE_FIELDS = ("step", "episode", "kind", "ret", "loss_q", "loss_pi")


def _curve_csv(curve: list[dict]) -> str:
    s = io.StringIO()
    w = csv.DictWriter(s, fieldnames=CURVE_FIELDS, lineterminator="\n")
    w.writeheader()
    for row in curve:
        w.writerow({k: (repr(float(v)) if isinstance(v, float) else v) for k, v in row.items()})
    return s.getvalue()

