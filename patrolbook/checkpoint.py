"""Checkpoints of a training run: the online and target weights and both configs, as plain
tensors and dicts, written atomically and read back with ``torch.load(weights_only=True)``,
so a file never runs code. Loading refuses, naming the problem, a file that is truncated or
corrupted, is not a patrolbook checkpoint, holds a NaN or infinite weight, or does not match
an expected config.
"""

from __future__ import annotations

import io
from pathlib import Path

import torch

from patrolbook.config import PatrolConfig, TrainConfig
from patrolbook.nets import ActorCritic, build_actor_critic
from patrolbook.storage import DamagedFileError, atomic_write_bytes, check_torch_file

__all__ = ["CheckpointError", "save_checkpoint", "load_checkpoint", "CHECKPOINT_FORMAT"]

CHECKPOINT_FORMAT = "patrolbook-ddpg-checkpoint"
CHECKPOINT_VERSION = 1


class CheckpointError(ValueError):
    """The file is missing, damaged or not a patrolbook checkpoint, or its contents do not
    fit (non-finite weights, weights of other nets, configs that differ)."""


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

    Raises CheckpointError if the file is missing, truncated or corrupted, is not a
    patrolbook checkpoint of this version, holds a NaN or infinite weight (the tensor is
    named) or weights that do not fit the nets its config builds, or if an expected config
    is given and differs (the differing fields are named); ValueError for another
    `which`. A checkpoint whose ``step`` is below ``TrainConfig.total_steps`` is from an
    unfinished run.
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
