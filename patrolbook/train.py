"""DDPG training on the patrol environment: one loop, readable top to bottom.

``train(TrainConfig(...))`` builds the networks, the replay buffer and the noise, and runs
the loop of Spinning Up's DDPG pseudocode with the small tested functions of
``patrolbook.ddpg``. Given ``out_dir`` it writes

* ``checkpoint.pt``: weights, the ``TrainConfig`` and the env's ``PatrolConfig`` as plain
  dicts, written atomically and read back with ``torch.load(weights_only=True)`` by
  :func:`load_checkpoint`;
* ``curve.csv``: one row per finished training episode and per validation, with no
  wall-clock columns, so a re-run with the same seed writes the same file.

Seeds come from ``patrolbook.seeds``: training episodes ``seeds.train_seed``, validation
``seeds.validation_seeds``; evaluation seeds are never used here.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import os
import shutil
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from patrolbook.config import PatrolConfig, check_field_types, known_fields
from patrolbook.ddpg import (GaussianNoise, OUNoise, ReplayBuffer, actor_loss, critic_loss,
                             explore, make_target, soft_update)
from patrolbook.env import ENV_ID
from patrolbook.nets import Actor, ActorCritic, Critic, Encoder
from patrolbook.seeds import MAX_TRAIN_SEED, VAL_SEED0, train_seed, validation_seeds
from patrolbook.storage import (DamagedFileError, atomic_write_bytes, atomic_write_text,
                                check_output_dir, check_torch_file, remove_stale)

__all__ = ["TrainConfig", "TrainResult", "train", "holds_run", "RUN_FILES", "build_actor_critic",
           "actor_policy",
           "save_checkpoint", "load_checkpoint", "CheckpointError", "VAL_SEED0",
           "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "patrolbook-ddpg-checkpoint"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class TrainConfig:
    """Every hyperparameter of a DDPG run. Validated: a value of the wrong type raises
    ``FieldTypeError`` (a TypeError and a ValueError), one out of range ValueError, each
    naming the field."""

    seed: int = 0
    """Seeds torch, numpy and the training episodes (``seed*1000 + k``). 0..89."""
    total_steps: int = 4_000
    """Environment steps (frames) of training."""
    learning_starts: int = 500
    """Steps of uniform random actions before the first update (fills the buffer)."""
    batch_size: int = 32
    update_every: int = 1
    """Env steps between update rounds."""
    updates_per_round: int = 1
    """Gradient updates (critic + actor) per round: update ratio = this / update_every."""
    gamma: float = 0.0
    """Discount. 0: the problem is a contextual bandit (see module docstring)."""
    polyak: float = 0.99
    """Target networks: theta_targ <- polyak theta_targ + (1 - polyak) theta. Kept even
    at gamma = 0, where they are the Polyak average of the nets (see ``deploy``)."""
    deploy: str = "target"
    """Which weights the run returns and the checkpoint marks as the policy: "online"
    (the trained nets) or "target" (their Polyak average, smoother: the online actor
    keeps jittering around the kink of the V-shaped Q). Both are saved. Measured with
    these defaults, normalized score on evaluation seeds 100000-100009, training seeds
    0 / 1 / 2: online 0.904 / 0.939 / 0.943, target 0.933 / 0.946 / 0.937."""
    lr_actor: float = 3e-3
    lr_critic: float = 3e-3
    lr_final_fraction: float = 1.0
    """Both learning rates decay linearly from learning_starts to the last step, down to
    this fraction (1 = constant)."""
    reward_scale: float = 100.0
    """The critic regresses reward_scale * r: raw rewards are ~1e-2 (E_d = 0.013 bit)."""
    pre_tanh_penalty: float = 1e-3
    """Weight of mean u^2 in the actor loss (keeps tanh out of saturation)."""
    noise: str = "gaussian"
    """Exploration noise: "gaussian" or "ou" (the paper's Ornstein-Uhlenbeck). Measured
    normalized scores, seeds 0/1/2, 3,000 steps: OU sigma 0.2 0.93/0.91/0.70 (hidden 64),
    -/0.83/0.95 (hidden 128); OU decaying to sigma 0.03: 0.86/0.92/0.63; Gaussian 0.4
    (hidden 128) 0.93/0.94/0.90. In a bandit the critic needs actions spread around the
    optimum to place the kink of Q(s, .) right; broad uncorrelated noise spreads them."""
    noise_sigma: float = 0.4
    noise_sigma_final: float | None = None
    """If set, sigma decays linearly from noise_sigma (at learning_starts) to this at the
    last step (DrQ-v2's std schedule): late samples concentrate near the actor's
    action, where the critic's slope must be right. None = constant."""
    ou_theta: float = 0.15
    ou_dt: float = 1.0
    """OU time step in env steps; dt = 1 gives lag-1 autocorrelation 1 - theta."""
    buffer_capacity: int = 20_000
    shared_encoder: bool = True
    """One encoder trained by the critic loss; the actor head sees detached features."""
    c1: int = 16
    c2: int = 32
    hidden: int = 128
    last_layer_init: float = 3e-3
    layer_norm: bool = False
    """DrQ-v2 trunk (Linear -> LayerNorm -> Tanh) at the start of each head."""
    bilinear_critic: bool = False
    """Critic head input [h, a, a*h] instead of [h, a] (see ``nets.Critic``)."""
    eval_every: int = 2_000
    """Steps between noise-free validation runs (and at the end); 0 = only at the end."""
    val_episodes: int = 1
    threads: int = 1
    """torch intra-op threads. Measured: 1 beats 2 on a shared 2-core machine."""

    def __post_init__(self) -> None:
        check_field_types(self)
        ints = dict(seed=0, total_steps=1, learning_starts=0, batch_size=1, update_every=1,
                    updates_per_round=0, buffer_capacity=1, c1=1, c2=1, hidden=1,
                    eval_every=0, val_episodes=0, threads=1)
        for name, lo in ints.items():
            if getattr(self, name) < lo:
                raise ValueError(f"TrainConfig.{name} must be an integer >= {lo}, "
                                 f"got {getattr(self, name)!r}")
        if self.seed > MAX_TRAIN_SEED:
            raise ValueError(f"TrainConfig.seed must be <= {MAX_TRAIN_SEED} (training episode "
                             f"seeds seed*1000+k stay below 90,000), got {self.seed}")
        floats = dict(gamma=(0.0, 1.0), polyak=(0.0, 1.0), lr_actor=(0.0, None),
                      lr_critic=(0.0, None), reward_scale=(0.0, None),
                      pre_tanh_penalty=(0.0, None), noise_sigma=(0.0, None),
                      lr_final_fraction=(0.0, 1.0), ou_theta=(0.0, None), ou_dt=(0.0, None),
                      last_layer_init=(0.0, None), noise_sigma_final=(0.0, None))
        for name, (lo, hi) in floats.items():
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and lo <= v <= (hi or math.inf)):
                raise ValueError(f"TrainConfig.{name} must be a finite number in "
                                 f"[{lo}, {hi if hi is not None else 'inf'}], got {v!r}")
        for name in ("lr_actor", "lr_critic", "reward_scale", "ou_theta", "ou_dt"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrainConfig.{name} must be positive, got {getattr(self, name)!r}")
        if self.deploy not in ("online", "target"):
            raise ValueError(f"TrainConfig.deploy must be 'online' or 'target', got {self.deploy!r}")
        if self.noise not in ("ou", "gaussian"):
            raise ValueError(f"TrainConfig.noise must be 'ou' or 'gaussian', got {self.noise!r}")
        if self.noise == "ou" and self.ou_theta * self.ou_dt >= 2:
            raise ValueError("TrainConfig.ou_theta * ou_dt must be < 2 (else OU diverges)")
        if self.learning_starts >= self.total_steps:
            raise ValueError(f"TrainConfig.learning_starts ({self.learning_starts}) must be "
                             f"below total_steps ({self.total_steps})")

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "TrainConfig":
        return cls(**known_fields(cls, d))


@dataclass
class TrainResult:
    ac: ActorCritic
    curve: list[dict]
    timing: dict
    """``total``: wall seconds of the run; ``env_steps`` and ``updates``: counts."""
    checkpoint: Path | None = None
    val_returns: list[float] = field(default_factory=list)


# ---------------------------------------------------------------------------- pieces
def build_actor_critic(cfg: TrainConfig) -> ActorCritic:
    kw = dict(c1=cfg.c1, c2=cfg.c2)
    ln = cfg.layer_norm
    if cfg.shared_encoder:
        enc = Encoder(**kw)
        return ActorCritic(Actor(enc, hidden=cfg.hidden, last_layer_init=cfg.last_layer_init,
                                 layer_norm=ln),
                           Critic(enc, hidden=cfg.hidden, layer_norm=ln,
                                  bilinear=cfg.bilinear_critic))
    return ActorCritic(Actor(hidden=cfg.hidden, last_layer_init=cfg.last_layer_init,
                             layer_norm=ln, **kw),
                       Critic(hidden=cfg.hidden, layer_norm=ln, bilinear=cfg.bilinear_critic,
                              **kw))


def make_noise(cfg: TrainConfig, rng: np.random.Generator):
    if cfg.noise == "ou":
        return OUNoise(1, theta=cfg.ou_theta, sigma=cfg.noise_sigma, dt=cfg.ou_dt, rng=rng)
    return GaussianNoise(1, sigma=cfg.noise_sigma, rng=rng)


def learning_progress(cfg: TrainConfig, t: int) -> float:
    """Share of the learning phase done at step t: 0 at learning_starts, towards 1 at the end."""
    return (t - cfg.learning_starts) / max(1, cfg.total_steps - cfg.learning_starts)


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


def actor_policy(actor: Actor):
    """A noise-free ``baselines.Policy``: (obs, info) -> action (1,) float32."""
    def policy(obs, info):
        with torch.no_grad():
            return actor(torch.from_numpy(np.ascontiguousarray(obs))).numpy()[0]
    return policy


def validate(env: gym.Env, actor: Actor, seeds) -> float:
    from patrolbook.baselines import rollout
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
    If it holds no run, the run is written there as it goes: checkpoints with their step,
    so an interrupted run keeps its last one, marked unfinished (step < total_steps). If
    it holds a run: FileExistsError, unless `overwrite`; then the new run is staged in a
    folder inside it and swapped in only when complete, so the old run is never replaced
    by a partial one. Other files in `out_dir` are never touched.
    """
    write_dir = _write_dir(Path(out_dir), overwrite) if out_dir is not None else None
    staged = write_dir is not None and write_dir != Path(out_dir)
    threads, deterministic = torch.get_num_threads(), torch.are_deterministic_algorithms_enabled()
    # The first call imports torch._inductor (about a second). Made here, before the bar
    # shows, so a Ctrl-C in the run never interrupts that import and breaks the restore below.
    torch.use_deterministic_algorithms(deterministic)
    bar = _progress(cfg.total_steps, progress)
    t_start = time.perf_counter()
    try:
        res = _train(cfg, env_cfg or PatrolConfig(), write_dir, bar)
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
    env, val_env = gym.make(ENV_ID, config=env_cfg), gym.make(ENV_ID, config=env_cfg)
    ac = build_actor_critic(cfg)
    actor, critic = ac.actor, ac.critic
    targ = make_target(ac)
    opt_q, opt_pi = _optimizers(cfg, ac)
    buf = ReplayBuffer(env.observation_space.shape, cfg.buffer_capacity, act_dim=1)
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
                a = explore(actor(torch.from_numpy(obs)).numpy()[0], noise())
        # 2. step the environment
        obs2, r, terminated, truncated, info = env.step(a)
        # 3. store (s, a, r, s', d); d = terminated only: truncation still bootstraps
        buf.add(obs, a, r, obs2, terminated)
        obs, ep_ret = obs2, ep_ret + r

        if terminated or truncated:
            curve.append(dict(step=t + 1, episode=episode, kind="train", ret=ep_ret,
                              loss_q=loss_q_val, loss_pi=loss_pi_val))
            episode += 1
            ep_ret = 0.0
            noise.reset()
            obs, info = env.reset(seed=train_seed(cfg.seed, episode))

        # 4. learn: update_every steps, updates_per_round gradient updates
        if t >= cfg.learning_starts and (t + 1) % cfg.update_every == 0:
            _set_lr(opt_q, cfg.lr_critic * lr_factor(cfg, t))
            _set_lr(opt_pi, cfg.lr_actor * lr_factor(cfg, t))
            for _ in range(cfg.updates_per_round):
                batch = buf.sample(cfg.batch_size, rng)
                # critic: min mean (Q(s,a) - backup)^2
                loss_q, q_info = critic_loss(critic, targ.actor, targ.critic, batch,
                                             gamma=cfg.gamma, reward_scale=cfg.reward_scale)
                opt_q.zero_grad(set_to_none=True)
                loss_q.backward()
                opt_q.step()
                # actor: max mean Q(s, mu(s)) (critic features of s reused, detached)
                loss_pi, _ = actor_loss(actor, critic, batch.obs, cfg.pre_tanh_penalty,
                                        critic_features=q_info["features"])
                opt_pi.zero_grad(set_to_none=True)
                loss_pi.backward()
                opt_pi.step()
                # targets: theta_targ <- polyak theta_targ + (1 - polyak) theta
                soft_update(targ, ac, cfg.polyak)
                updates += 1
                loss_q_val, loss_pi_val = float(loss_q.detach()), float(loss_pi.detach())

        # 5. validate without noise, every eval_every steps and at the end
        last = t + 1 == cfg.total_steps
        if cfg.val_episodes and ((cfg.eval_every and (t + 1) % cfg.eval_every == 0) or last):
            val_returns.append(validate(val_env, actor, val_seeds))
            curve.append(dict(step=t + 1, episode=episode, kind="val", ret=val_returns[-1],
                              loss_q=loss_q_val, loss_pi=loss_pi_val))
            if out_dir is not None:  # an interrupted run keeps its last good checkpoint
                _write_run(Path(out_dir), ac, targ, cfg, env_cfg, t + 1, curve)
        if bar is not None:
            bar.update(1)
            if (t + 1) % 100 == 0 or last:
                bar.set_postfix(ret=_last(curve, "train"), val=_last(curve, "val"),
                                loss_q=f"{loss_q_val:.3g}", loss_pi=f"{loss_pi_val:.3g}",
                                refresh=False)
    if bar is not None:
        bar.close()

    ckpt = None
    if out_dir is not None:
        ckpt = _write_run(Path(out_dir), ac, targ, cfg, env_cfg, cfg.total_steps, curve)
    if cfg.deploy == "target":
        ac.load_state_dict(targ.state_dict())
    return TrainResult(ac=ac, curve=curve, checkpoint=ckpt, val_returns=val_returns,
                       timing=dict(env_steps=cfg.total_steps, updates=updates))


def _optimizers(cfg: TrainConfig, ac: ActorCritic):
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


# ---------------------------------------------------------------------------- checkpoints
class CheckpointError(ValueError):
    """The file is not a patrolbook checkpoint, or its configs do not match."""


def save_checkpoint(path, ac: ActorCritic, cfg: TrainConfig, env_cfg: PatrolConfig,
                    step: int, target: ActorCritic | None = None) -> Path:
    """Online (and target) weights + both configs as plain dicts, written atomically."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "step": int(step),
        "train_config": cfg.to_dict(),
        "env_config": env_cfg.to_dict(),
        "state_dict": ac.state_dict(),
        "target_state_dict": (target if target is not None else ac).state_dict(),
    }
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(Path(path), buf.getvalue())
    return Path(path)


def load_checkpoint(path, expect_train_config: TrainConfig | None = None,
                    expect_env_config: PatrolConfig | None = None, which: str = "deploy"):
    """Load ``(ActorCritic, TrainConfig, PatrolConfig, step)`` with ``weights_only=True``.

    ``which``: "deploy" (the weights ``TrainConfig.deploy`` names), "online" or "target".

    Raises CheckpointError if the file is truncated or corrupted, is not a patrolbook
    checkpoint, holds a NaN or infinite weight (the tensor is named), or if an expected
    config is given and differs (the differing fields are named). A checkpoint whose
    ``step`` is below ``TrainConfig.total_steps`` is from an unfinished run.
    """
    path = Path(path)
    if path.is_dir():
        path = path / "checkpoint.pt"
    if not path.exists():
        raise CheckpointError(f"no checkpoint at {path}: train first "
                              f"(python -m patrolbook train --seed 0 --out DIR)")
    try:
        check_torch_file(path)
    except DamagedFileError as e:
        raise CheckpointError(f"{e}: not a patrolbook checkpoint that can be loaded") from None
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # a pickle with code in it, or not a torch payload
        raise CheckpointError(f"{path} is not a patrolbook checkpoint "
                              f"(torch.load(weights_only=True) failed: {e.__class__.__name__})") from e
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path} is not a patrolbook checkpoint (missing format tag "
                              f"{CHECKPOINT_FORMAT!r})")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')!r}, "
                              f"this patrolbook reads version {CHECKPOINT_VERSION}")
    try:
        cfg = TrainConfig.from_dict(payload["train_config"])
        env_cfg = PatrolConfig.from_dict(payload["env_config"])
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: invalid configs in checkpoint: {e}") from e
    for name, want, have in (("TrainConfig", expect_train_config, cfg),
                             ("PatrolConfig", expect_env_config, env_cfg)):
        if want is not None and want != have:
            diff = [f"{k}: checkpoint {v!r} != expected {want.to_dict()[k]!r}"
                    for k, v in have.to_dict().items() if want.to_dict()[k] != v]
            raise CheckpointError(f"{path}: {name} mismatch: " + "; ".join(diff))
    if which not in ("deploy", "online", "target"):
        raise ValueError(f"which must be 'deploy', 'online' or 'target', got {which!r}")
    if which == "deploy":
        which = cfg.deploy
    _check_finite(path, payload)
    ac = build_actor_critic(cfg)
    try:
        ac.load_state_dict(payload["state_dict" if which == "online" else "target_state_dict"])
    except (KeyError, RuntimeError) as e:
        raise CheckpointError(f"{path}: weights do not fit the configured networks: {e}") from e
    ac.eval()
    return ac, cfg, env_cfg, int(payload.get("step", 0))


def _check_finite(path: Path, payload: dict) -> None:
    for key in ("state_dict", "target_state_dict"):
        for name, t in (payload.get(key) or {}).items():
            if isinstance(t, torch.Tensor) and t.is_floating_point() and not t.isfinite().all():
                n = int((~t.isfinite()).sum())
                raise CheckpointError(f"{path}: {key}[{name!r}] holds {n} non-finite value(s) "
                                      f"(NaN or inf): not a usable checkpoint")
