"""Grad-CAM explanations judged against the simulator's ground truth.

The patrol paper shows Grad-CAM pictures; our simulator also knows where every person
is, so an explanation can be scored. This module drives an actor without noise through
evaluation episodes and records, for every frame, the people mask; for every
`intervene_every`-th frame with people in view it also records that frame re-rendered
without each of them, the same world state otherwise. `score` then asks `gradcam`
for the maps and metrics:

- `people_energy_ratio`: energy pointing game of the slow-down map on the people masks
  (1.0 = chance);
- `randomized_rank_corr`: rank correlation of the maps of the trained and the fully
  randomised actor (Adebayo et al. 2018; low = the map depends on what was learned),
  averaged over several independent random draws (one draw's correlation varies widely
  from draw to draw; chapter 6 shows the spread);
- `intervention_rank_corr`: rank correlation, over (frame, person) pairs, between the
  speed change when that person is removed and the signed map's mass on them, its sign
  chosen so that a faithful map scores > 0. Also on the pre-tanh decision u, the quantity
  the map explains: where tanh saturates, removing one person barely moves the speed.

On the physical patrol (`record(..., env_id=ENV_ID_V1)`) the actor takes each frame with
the speed it observed; the maps explain the commanded speed, and a re-rendered frame keeps
its frame's observed speed.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torch import nn

from . import gradcam
from . import ENV_ID
from .baselines import actor_policy, make_env, rollout
from .config import PatrolConfig
from .env import action_to_speed
from .evaluate import check_eval_seeds, eval_seeds, load_scored_run  # noqa: F401  (re-exported)


@dataclass
class Intervention:
    frame: int                 # index into Record.frames
    people: np.ndarray         # (n,) indices of the people in view
    without: np.ndarray        # (n, H, W, 3) the frame re-rendered without each of them
    masks: np.ndarray          # (n, H, W) bool mask of each person in the frame


@dataclass
class Record:
    """Evaluation episodes, frame by frame, with the ground truth to judge maps by.

    On PatrolAisle-v1 the actor also observes its speed: `speed` holds it for every frame
    (None on v0), and `inputs` pairs the two as the actor takes them."""
    frames: np.ndarray         # (N, H, W, 3) uint8
    masks: np.ndarray          # (N, H, W) bool people masks
    episode: np.ndarray        # (N,) seed of the episode each frame belongs to
    rollouts: list = field(default_factory=list)
    interventions: list[Intervention] = field(default_factory=list)
    speed: np.ndarray | None = None    # (N,) float32 observed speed, m/s (v1 only)

    def inputs(self, idx=slice(None), frames: np.ndarray | None = None):
        """The actor's input for frames `idx`: the images, or on v1 a dict of the images and
        their observed speeds. `frames` replaces the images (e.g. re-renders of those frames)."""
        images = self.frames[idx] if frames is None else frames
        if self.speed is None:
            return images
        return {"image": images, "speed": self.speed[idx].reshape(-1, 1)}


def record(actor: nn.Module, seeds, cfg: PatrolConfig | None = None,
           intervene_every: int = 4, env_id: str = ENV_ID) -> Record:
    """Drive `actor` through the evaluation episodes `seeds` of `env_id` and record the
    ground truth."""
    seeds = check_eval_seeds(seeds)
    cfg = cfg or PatrolConfig()
    env = make_env(cfg, env_id)
    frames, masks, episode, interventions, rollouts, speed = [], [], [], [], [], []

    def on_step(u, obs):
        t = len(frames)
        if isinstance(obs, dict):
            obs, v = obs["image"], obs["speed"][0]
            speed.append(v)
        frames.append(obs)
        masks.append(u.people_mask())
        episode.append(seed)
        if intervene_every and t % intervene_every == 0:
            ids, pm = u.person_masks()
            seen = pm.any(axis=(1, 2))  # a person at the very edge may cover no pixel centre
            ids, pm = ids[seen], pm[seen]
            if len(ids):
                without = np.stack([u.render_frame(exclude=(i,)) for i in ids])
                interventions.append(Intervention(t, ids, without, pm))

    for seed in seeds:
        rollouts.append(rollout(env, actor_policy(actor), seed, on_step=on_step))
    return Record(np.stack(frames), np.stack(masks), np.array(episode), rollouts, interventions,
                  np.array(speed, np.float32) if speed else None)


def _batched(actor: nn.Module, fn, inputs, batch: int) -> np.ndarray:
    """`fn` (no grad) on `inputs` (images or a dict of rows), `batch` rows at a time."""
    n = len(gradcam.image_of(inputs))
    out = []
    with torch.no_grad():
        for i in range(0, n, batch):
            rows = gradcam.model_input(actor, gradcam.rows_of(inputs, slice(i, i + batch)))
            out.append(fn(rows).numpy().reshape(-1))
    return np.concatenate(out) if out else np.zeros(0)


def speeds(actor: nn.Module, inputs, cfg: PatrolConfig, batch: int = 512) -> np.ndarray:
    """The speed in m/s the actor commands for each input (images, or v1's dict; no noise)."""
    return action_to_speed(_batched(actor, actor, inputs, batch), cfg)


def parameter_layers_top_down(actor: nn.Module) -> list[str]:
    """Names of the actor's modules that own parameters, output layer first."""
    return [n for n, m in actor.named_modules() if n and any(True for _ in m.parameters(False))][::-1]


def pre_tanh(actor: nn.Module, inputs, batch: int = 512) -> np.ndarray:
    """The actor's raw speed decision u for each input (images, or v1's dict)."""
    return _batched(actor, actor.pre_tanh, inputs, batch)


def intervention(actor: nn.Module, rec: Record, maps: np.ndarray, cfg: PatrolConfig,
                 on: str = "speed"):
    """Pool every (frame, person) pair: change on removal vs signed mass on the person.

    `on="speed"` measures the change of the commanded speed in m/s, `on="pre_tanh"` that of
    u. On v1 a re-rendered frame keeps its frame's observed speed."""
    if not rec.interventions:
        return gradcam.intervention_corr(np.zeros(0), np.zeros(0))
    out = {"speed": lambda x: speeds(actor, x, cfg), "pre_tanh": lambda x: pre_tanh(actor, x)}[on]
    idx = np.array([iv.frame for iv in rec.interventions])
    n = [len(iv.people) for iv in rec.interventions]
    v = out(rec.inputs(idx))
    v_without = out(rec.inputs(np.repeat(idx, n),
                               frames=np.concatenate([iv.without for iv in rec.interventions])))
    delta = v_without - np.repeat(v, n)
    mass = np.concatenate([[maps[iv.frame][m].sum() for m in iv.masks] for iv in rec.interventions])
    return gradcam.intervention_corr(delta, mass)


def score(actor: nn.Module, rec: Record, cfg: PatrolConfig | None = None, seed: int = 0,
          sanity_frames: int = 200, sanity_draws: int = 5) -> dict:
    """All ground-truth metrics of the actor's Grad-CAM maps on the recorded episodes."""
    cfg = cfg or PatrolConfig()
    maps = gradcam.gradcam(actor, None, rec.inputs())
    ep = gradcam.energy_pointing(gradcam.slow_down(maps), rec.masks)
    with_people = np.flatnonzero(rec.masks.any(axis=(1, 2)))
    if not len(with_people):
        raise ValueError(f"none of the {len(rec.frames)} recorded frames shows a person: the maps "
                         "cannot be scored against people; record more episodes")
    pick = with_people[np.linspace(0, len(with_people) - 1, min(sanity_frames, len(with_people)))
                       .astype(int)]
    layers = parameter_layers_top_down(actor)
    draws = [gradcam.sanity_randomization(actor, rec.inputs(pick), layers, seed=seed + 1000 * k)
             for k in range(sanity_draws)]  # independent random weights for each draw
    stage_means = np.mean([d.mean_rho for d in draws], axis=0)
    iv = intervention(actor, rec, maps, cfg)
    iv_u = intervention(actor, rec, maps, cfg, on="pre_tanh")
    return {
        "people_energy_ratio": ep.ratio,
        "people_energy_ratio_mass_weighted": ep.ratio_mass_weighted,
        "frames": ep.n_frames, "frames_used": ep.n_used,
        "frames_without_people": ep.n_no_people, "frames_with_zero_map": ep.n_zero_map,
        "randomized_rank_corr": float(stage_means[-1]),
        "randomized_rank_corr_per_draw": [d.mean_rho[-1] for d in draws],
        "sanity_stages": [{"randomized": st[-1], "mean_rank_corr": float(r)}
                          for st, r in zip(draws[0].stages, stage_means)],
        "sanity_frames": int(len(pick)), "sanity_draws": sanity_draws,
        "intervention_rank_corr": iv.rho, "intervention_pairs": iv.n_pairs,
        "intervention_rank_corr_pre_tanh": iv_u.rho,
    }


# --- the command line: python -m patrolbook explain DIR --episodes N --seed S ---------------
def register_cli(subparsers) -> None:
    p = subparsers.add_parser("explain", help="score Grad-CAM maps against the ground truth")
    p.add_argument("dir", help="run directory (or checkpoint file) written by train")
    p.add_argument("--episodes", type=int, default=3)
    p.add_argument("--seed", type=int, default=100_000, help="first evaluation seed (>= 100000)")
    p.add_argument("--figures", default=None, help="folder to write example overlays into")
    p.set_defaults(func=_cmd_explain)


def _cmd_explain(args) -> int:
    from .storage import check_output_dir
    try:
        seeds = eval_seeds(args.episodes, args.seed)
    except ValueError as e:
        raise SystemExit(f"patrolbook explain: error: {e}") from None
    ac, cfg, env_cfg, _, finished = load_scored_run(args.dir, "explain")
    if args.figures:
        check_output_dir(args.figures, "--figures")
    rec = record(ac.actor, seeds, env_cfg, env_id=cfg.env_id)
    try:
        result = score(ac.actor, rec, env_cfg)
    except ValueError as e:
        raise SystemExit(f"patrolbook explain: error: {e}") from None
    print(json.dumps({"checkpoint": str(args.dir), "env_id": cfg.env_id, "seeds": [seeds[0], seeds[-1]],
                      "finished": finished, **result}), flush=True)
    if args.figures:  # a side file: written after the result is out
        write_figures(ac.actor, rec, Path(args.figures))
    return 0


def write_figures(actor: nn.Module, rec: Record, out: Path, n: int = 6) -> None:
    """Overlays of both directions for the `n` frames with the most people pixels."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    out.mkdir(parents=True, exist_ok=True)
    pick = np.argsort(-rec.masks.sum(axis=(1, 2)), kind="stable")[:n]
    maps = gradcam.gradcam(actor, None, rec.inputs(pick))
    vmax = gradcam.shared_vmax(maps)
    fig, axes = plt.subplots(2, n, figsize=(2.2 * n, 4.6))
    for j, (frame, m) in enumerate(zip(rec.frames[pick], maps)):
        gradcam.overlay(axes[0, j], frame, gradcam.speed_up(m), vmax, title="speed-up")
        gradcam.overlay(axes[1, j], frame, gradcam.slow_down(m), vmax, title="slow-down")
    fig.savefig(out / "gradcam_overlays.png", dpi=120, bbox_inches="tight")
    plt.close(fig)
