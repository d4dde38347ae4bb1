"""Scoring Grad-CAM maps against ground truth a real camera lacks.

The simulator knows the people masks, and can re-render a frame without one person:

* :func:`energy_pointing`: share of slow-down mass on the people mask vs. the share of
  pixels that are people (the energy-based pointing game of Score-CAM, Wang et al. 2020);
* :func:`sanity_randomization`: cascading weight randomisation (Adebayo et al. 2018);
* :func:`intervention_corr`: remove one person, re-render, and rank-correlate the speed
  change with the map's mass on that person (the pairs are collected by
  ``patrolbook.explain.intervention``);
* :func:`deletion_curve`: delete pixels in map order and watch the action.

This module needs torch and numpy only and never imports the environment: it takes a
model, frames and masks.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import torch
from torch import nn

from .core import gradcam, model_input

__all__ = [
    "rankdata", "spearman", "EnergyPointingResult", "energy_pointing",
    "SanityResult", "sanity_randomization", "InterventionResult", "intervention_corr",
    "DeletionCurve", "deletion_curve",
]


def rankdata(x) -> np.ndarray:
    """Ranks 1..n of a 1-D array, ties get the average of their ranks (like scipy's)."""
    x = np.asarray(x).ravel()
    n = x.size
    order = np.argsort(x, kind="mergesort")
    xs = x[order]
    # start index of each run of equal values in sorted order
    new_run = np.concatenate([[True], xs[1:] != xs[:-1]]) if n else np.zeros(0, bool)
    run_id = np.cumsum(new_run) - 1
    starts = np.flatnonzero(new_run)
    ends = np.concatenate([starts[1:], [n]])             # exclusive
    avg = (starts + 1 + ends) / 2.0                       # mean of ranks start+1..end
    ranks = np.empty(n, dtype=np.float64)
    ranks[order] = avg[run_id]
    return ranks


def spearman(x, y) -> float:
    """Spearman rank correlation (Pearson correlation of average-tie ranks).

    Returns NaN when either input is constant (the correlation is undefined).
    """
    x = np.asarray(x, dtype=np.float64).ravel()
    y = np.asarray(y, dtype=np.float64).ravel()
    if x.shape != y.shape:
        raise ValueError(f"spearman: shapes differ {x.shape} vs {y.shape}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("spearman: inputs contain NaN or inf")
    if x.size < 2:
        return float("nan")
    rx = rankdata(x)
    ry = rankdata(y)
    rx -= rx.mean()
    ry -= ry.mean()
    den = np.sqrt((rx * rx).sum() * (ry * ry).sum())
    if den == 0:
        return float("nan")
    return float((rx * ry).sum() / den)


# --------------------------------------------------------------------------- energy pointing


@dataclass
class EnergyPointingResult:
    """Pooled energy-based pointing game.

    ratio: (mass on masks / total mass) / (mask pixels / pixels), pooled over the used
        frames; 1 = no better than spreading mass over pixels, > 1 = the map points at
        people. NaN if no frame is used.
    share: mass on masks / total mass (the numerator).
    baseline: mask pixels / pixels over the used frames (the denominator).
    ratio_mass_weighted: share / (sum_f m_f p_f / sum_f m_f), m_f the frame's total mass
        and p_f its mask fraction. It is exactly 1 for maps that are uniform within each
        frame whatever their per-frame mass, whereas ``ratio`` is not when crowded frames
        carry more mass (they also have larger masks). Report it next to ``ratio``.
    n_used: frames with people and a non-zero map (the pooled frames).
    n_no_people: frames whose mask is empty (not pooled).
    n_zero_map: frames with people whose map is zero everywhere (not pooled: they carry
        no mass to point with; counted here so they are never silently dropped).
    n_frames: all frames given.
    """

    ratio: float
    share: float
    baseline: float
    ratio_mass_weighted: float
    n_used: int
    n_no_people: int
    n_zero_map: int
    n_frames: int


def energy_pointing(slow_maps, masks) -> EnergyPointingResult:
    """Energy pointing game of slow-down maps against people masks.

    Args:
        slow_maps: (N,H,W) non-negative maps at frame resolution, e.g.
            ``slow_down(gradcam(...))``. Negative values raise (pass the relu'd map).
        masks: (N,H,W) bool people masks of the same frames.
    """
    maps = np.asarray(slow_maps, dtype=np.float64)
    masks = np.asarray(masks)
    if maps.ndim == 2:
        maps, masks = maps[None], masks[None]
    if maps.shape != masks.shape:
        raise ValueError(f"maps {maps.shape} and masks {masks.shape} must match (N,H,W)")
    if masks.dtype != bool:
        raise ValueError(f"masks must be bool, got {masks.dtype}")
    if (maps < 0).any():
        raise ValueError("energy_pointing needs non-negative maps; pass slow_down(map)")
    n = maps.shape[0]
    has_people = masks.reshape(n, -1).any(axis=1)
    mass = maps.reshape(n, -1).sum(axis=1)
    zero = has_people & (mass == 0)
    used = has_people & (mass > 0)
    m = maps[used]
    k = masks[used]
    on = float((m * k).sum())
    tot = float(mass[used].sum())
    mask_px = k.sum(axis=(1, 2)).astype(np.float64)
    px = float(np.prod(maps.shape[1:]))
    if used.any():
        share = on / tot
        baseline = float(mask_px.sum() / (px * used.sum()))
        p_f = mask_px / px
        mw_base = float((mass[used] * p_f).sum() / tot)
        ratio, ratio_mw = share / baseline, share / mw_base
    else:
        share = baseline = ratio = ratio_mw = float("nan")
    return EnergyPointingResult(ratio=ratio, share=share, baseline=baseline,
                                ratio_mass_weighted=ratio_mw, n_used=int(used.sum()),
                                n_no_people=int((~has_people).sum()),
                                n_zero_map=int(zero.sum()), n_frames=n)


# --------------------------------------------------------------------------- sanity check


@dataclass
class SanityResult:
    """Cascading randomisation (Adebayo et al. 2018).

    stages[i] names the layers randomised at stage i (cumulative, top first).
    mean_rho[i]: mean over frames of Spearman(|trained map|, |randomised map|).
    rho[i]: (N,) per-frame values (NaN where a map is constant, e.g. all zero).
    n_nan[i]: frames whose correlation is undefined (excluded from the mean, counted).
    """

    stages: list[list[str]]
    mean_rho: list[float]
    rho: list[np.ndarray]
    n_nan: list[int]


def _reinit_module(module: nn.Module, seed: int) -> None:
    """Re-draw a module's parameters with each layer's default initialisation, seeded (not
    necessarily the distribution the network started from: a layer initialised otherwise, such
    as the actor's small output layer, gets its default range).

    Uses ``reset_parameters`` (the layer's default init) under a forked torch RNG, so
    the global RNG state is left as found. Parameters of modules without it are drawn
    from N(0, std of the current values) with a seeded generator.
    """
    touched = False
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        for sub in module.modules():
            if hasattr(sub, "reset_parameters") and any(True for _ in sub.parameters(recurse=False)):
                sub.reset_parameters()
                touched = True
            elif any(True for _ in sub.parameters(recurse=False)):
                gen = torch.Generator().manual_seed(seed)
                with torch.no_grad():
                    for p in sub.parameters(recurse=False):
                        std = float(p.std()) if p.numel() > 1 else 1.0
                        p.copy_(torch.randn(p.shape, generator=gen) * (std or 1.0))
                touched = True
    if not touched:
        raise ValueError(f"module {type(module).__name__} has no parameters to randomise")


def sanity_randomization(actor: nn.Module, frames, layers_top_down: Sequence[str], seed: int,
                         *, layer: str | None = None, target: str | None = None,
                         batch_size: int = 256) -> SanityResult:
    """Model-parameter randomisation test, cascading from the top layer down.

    On a deep copy of ``actor`` (the original is never modified), stage i re-initialises
    the parameters of ``layers_top_down[i]`` (names from ``actor.named_modules()``, e.g.
    ``["head.4", "head.2", "head.0", "encoder.conv2", "encoder.conv1"]``) on top of the layers
    already randomised, with seed ``seed + i``. After each stage the Grad-CAM maps of the
    frames are recomputed and compared with the trained actor's by the per-frame Spearman
    correlation of the absolute signed maps at frame resolution. A faithful explanation
    changes when the weights do: the correlation should fall.

    ``frames``: what the actor takes, as for :func:`~.core.gradcam` (images, or a dict).
    ``layer``: name of the hooked module (default: the copy's ``last_conv``).
    ``target``: name of the target method (default ``"pre_tanh"``).
    """
    names = dict(actor.named_modules())
    missing = [n for n in layers_top_down if n not in names]
    if missing:
        raise KeyError(f"unknown layer names {missing}; available: {sorted(n for n in names if n)}")

    def maps_of(model):
        tgt = getattr(model, target) if target is not None else None
        lay = model.get_submodule(layer) if layer is not None else None
        return gradcam(model, lay, frames, tgt, batch_size=batch_size)

    ref = np.abs(maps_of(actor))
    ref = ref.reshape(len(ref), -1)
    rnd = copy.deepcopy(actor)
    stages, mean_rho, rhos, n_nan = [], [], [], []
    done: list[str] = []
    for i, name in enumerate(layers_top_down):
        _reinit_module(rnd.get_submodule(name), seed + i)
        done.append(name)
        cur = np.abs(maps_of(rnd)).reshape(len(ref), -1)
        rho = np.array([spearman(a, b) if (np.ptp(a) > 0 and np.ptp(b) > 0) else np.nan
                        for a, b in zip(ref, cur)])
        finite = np.isfinite(rho)
        stages.append(list(done))
        mean_rho.append(float(rho[finite].mean()) if finite.any() else float("nan"))
        rhos.append(rho)
        n_nan.append(int((~finite).sum()))
    return SanityResult(stages=stages, mean_rho=mean_rho, rho=rhos, n_nan=n_nan)


# --------------------------------------------------------------------------- intervention


@dataclass
class InterventionResult:
    """Pooled rank correlation of Δ (the output's change) with −(signed mass), over
    (frame, person) pairs.

    rho: Spearman(delta, -signed_mass); > 0 means the map ranks people like their
        causal effect on the speed (faithful), NaN if either side is constant.
    n_pairs: number of (frame, person) pairs pooled.
    delta, signed_mass: the pooled samples (for plots).
    """

    rho: float
    n_pairs: int
    delta: np.ndarray = field(repr=False)
    signed_mass: np.ndarray = field(repr=False)


def intervention_corr(delta, signed_mass) -> InterventionResult:
    """Rank agreement between the effect of removing a person and the map's verdict.

    Args:
        delta: (n,) ``out(frame without person) - out(frame)`` per pair, ``out`` the
            output explained: the speed in m/s, or the pre-tanh decision u.
        signed_mass: (n,) sum of the *signed* map over that person's mask.

    Sign convention: removing a person who slows the robot raises the speed (Δ > 0), and
    such a person carries negative signed mass. We correlate Δ with −(signed mass),
    so a faithful map gives a positive correlation.
    """
    d = np.asarray(delta, dtype=np.float64).ravel()
    m = np.asarray(signed_mass, dtype=np.float64).ravel()
    if d.shape != m.shape:
        raise ValueError(f"delta {d.shape} and signed_mass {m.shape} must match")
    return InterventionResult(rho=spearman(d, -m), n_pairs=int(d.size),
                              delta=d, signed_mass=m)


def _outputs(model, frames, output_fn) -> np.ndarray:
    """The model's output per frame (the action in [-1, 1]), or ``output_fn``'s value."""
    if output_fn is not None:
        return np.asarray(output_fn(frames), dtype=np.float64).reshape(len(frames))
    modes = [(m, m.training) for m in model.modules()]
    try:
        model.eval()
        with torch.no_grad():
            out = model(model_input(model, frames))
    finally:
        for mod, was_training in modes:
            mod.training = was_training
    return out.detach().cpu().double().numpy().reshape(len(frames))


# --------------------------------------------------------------------------- deletion curve


@dataclass
class DeletionCurve:
    """fractions: (steps+1,) share of pixels deleted; actions: the model's output (the action
    in [-1, 1], or ``output_fn``'s value) after deleting them."""

    fractions: np.ndarray
    actions: np.ndarray


def deletion_curve(model: nn.Module, frame, cam, steps: int = 20, *, baseline=None,
                   seed: int = 0, output_fn=None) -> DeletionCurve:
    """Delete pixels in order of decreasing ``cam`` value and record the model's output.

    Deleted pixels take the ``baseline`` colour (default: the per-channel median of the
    frame, which on our mostly empty floor is the floor colour). Pixels with equal map
    values (e.g. the zeros of a relu'd map) are deleted in a seeded random order, not in
    raster order. Pass ``slow_down(map)`` and a faithful map makes the speed *rise*
    quickly; ``speed_up(map)`` makes it fall. A random map (``rng.random((H, W))``)
    gives the reference curve to compare against.

    Returns the fractions ``k/steps`` (k = 0..steps) and the model's output (the action,
    or ``output_fn``'s value) on the frame with ``round(fraction * H * W)`` pixels deleted.
    All steps+1 frames go through the model in one batch.
    """
    frame = np.asarray(frame)
    cam = np.asarray(cam, dtype=np.float64)
    h, w = frame.shape[:2]
    if cam.shape != (h, w):
        raise ValueError(f"map {cam.shape} must have the frame's size {(h, w)}")
    if baseline is None:
        baseline = np.median(frame.reshape(h * w, -1), axis=0).astype(frame.dtype)
    baseline = np.broadcast_to(np.asarray(baseline, dtype=frame.dtype), frame.shape[2:])
    rng = np.random.default_rng(seed)
    order = np.lexsort((rng.random(h * w), -cam.ravel()))   # primary key: -cam
    fractions = np.arange(steps + 1) / steps
    counts = np.round(fractions * h * w).astype(int)
    batch = np.repeat(frame[None], steps + 1, axis=0).reshape(steps + 1, h * w, *frame.shape[2:])
    for s, n in enumerate(counts):
        batch[s, order[:n]] = baseline
    batch = batch.reshape(steps + 1, *frame.shape)
    return DeletionCurve(fractions=fractions, actions=_outputs(model, batch, output_fn))
