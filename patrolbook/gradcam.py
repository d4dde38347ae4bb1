"""Grad-CAM for the speed actor, and the scoring of its maps against ground truth.

Grad-CAM (Selvaraju et al., ICCV 2017) explains one scalar decision of a CNN. Here the
scalar is the actor's raw speed decision before the squashing tanh,
``u = actor.pre_tanh(obs)`` (the Grad-CAM paper likewise uses the pre-softmax class
score). With ``A^k`` the k-th feature map of the hooked layer (the last conv layer,
``actor.last_conv``)::

    alpha_k = 1/(h*w) * sum_ij  du / dA^k_ij            (one weight per channel)
    M       = sum_k alpha_k A^k                          (signed map, h x w)
    map     = bilinear_upsample(M, frame size)           (align_corners=False)

The signed map is kept. With one scalar output, a region that *slows the robot down*
has a negative contribution, so the usual final ReLU would delete exactly the people we
want to see. We therefore provide both directions:

* :func:`speed_up` ``= relu(map)``  (the usual Grad-CAM map for "drive faster"),
* :func:`slow_down` ``= relu(-map)`` (the counterfactual form of Selvaraju et al.,
  i.e. Grad-CAM of ``-u``).

The patrol paper mentions neither the ReLU nor the counterfactual form; both are our
reading of the Grad-CAM paper. Values are returned raw (no per-map normalisation):
normalising each map to [0, 1] would hide saturation. Normalise only for display, with
one shared scale per figure (:func:`shared_vmax`). :func:`overlay` draws a map over the frame
in grey, so that every colour in the picture is the map's and none the scene's.

Metrics score the maps against ground truth a real camera lacks: the simulator's people
masks, and the same frame re-rendered without one person:

* :func:`energy_pointing` — share of slow-down mass on the people mask vs. the share of
  pixels that are people (the energy-based pointing game of Score-CAM, Wang et al. 2020);
* :func:`sanity_randomization` — cascading weight randomisation (Adebayo et al. 2018);
* :func:`intervention_corr` / :func:`intervention_rank_corr` — remove one person,
  re-render, compare the speed change with the map's mass on that person;
* :func:`deletion_curve` — delete pixels in map order and watch the speed.

This module needs torch and numpy only (the display helpers import matplotlib, and
OpenCV through ``reward.gray``, lazily) and never imports the environment: it takes a
model, frames and masks, and callables where the simulator has to re-render.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from typing import Any, Callable, Iterable, Sequence

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

__all__ = [
    "GradCAMResult", "gradcam", "gradcam_full", "speed_up", "slow_down",
    "shared_vmax", "overlay_rgb", "overlay", "add_colorbar",
    "rankdata", "spearman",
    "EnergyPointingResult", "energy_pointing",
    "SanityResult", "sanity_randomization",
    "InterventionResult", "intervention_corr", "intervention_samples", "intervention_rank_corr",
    "DeletionCurve", "deletion_curve",
]


# --------------------------------------------------------------------------- Grad-CAM core


@dataclass
class GradCAMResult:
    """Everything one Grad-CAM call computes. All arrays are float32 numpy on the CPU.

    maps:        (B, H, W) signed maps upsampled to frame size (raw values).
    maps_lowres: (B, h, w) signed maps at the hooked layer's resolution.
    alpha:       (B, K) channel weights, spatial mean of d target / d A^k.
    target:      (B,) the explained scalar per frame (default: pre-tanh speed decision u).
    """

    maps: np.ndarray
    maps_lowres: np.ndarray
    alpha: np.ndarray
    target: np.ndarray


def _resolve_layer(model: nn.Module, layer: nn.Module | str | None) -> nn.Module:
    if layer is None:
        if not hasattr(model, "last_conv"):
            raise ValueError("layer=None needs model.last_conv; pass the layer (module or "
                             "submodule name) to hook")
        return model.last_conv
    if isinstance(layer, str):
        return model.get_submodule(layer)
    return layer


def _as_tensor(frames: Any, device: torch.device) -> torch.Tensor:
    if isinstance(frames, np.ndarray):
        frames = torch.from_numpy(np.ascontiguousarray(frames))
    elif not isinstance(frames, torch.Tensor):
        frames = torch.as_tensor(np.asarray(frames))
    if frames.is_inference():  # created under torch.inference_mode(): cannot enter autograd
        with torch.inference_mode(False):
            frames = frames.clone()
    return frames.to(device)


def _model_device(model: nn.Module) -> torch.device:
    for p in model.parameters():
        return p.device
    return torch.device("cpu")


def _gradcam_chunk(model, layer, x, target, out_size):
    captured: list[torch.Tensor] = []

    def hook(_module, _inputs, output):
        if not isinstance(output, torch.Tensor) or output.ndim != 4:
            raise ValueError("the hooked layer must output one (B,K,h,w) tensor, got "
                             f"{type(output).__name__} {getattr(output, 'shape', '')}")
        if captured:
            raise RuntimeError("the hooked layer ran more than once in one target "
                               "evaluation; Grad-CAM needs a single A per frame")
        # Our own leaf copy of A: its values cannot be changed by a later in-place op
        # (e.g. ReLU(inplace=True) after a conv), it requires grad even if every
        # parameter is frozen, and backward stops here (nothing below it is needed).
        a = output.detach().clone().requires_grad_(True)
        captured.append(a)
        # Downstream layers get a *separate* tensor (a non-leaf, so in-place ops on it
        # are legal); its gradient flows back into `a` unchanged.
        return a.clone()

    handle = layer.register_forward_hook(hook)
    try:
        t = target(x)
    finally:
        handle.remove()
    if not captured:
        raise RuntimeError("the hooked layer was not called while computing the target; "
                           "is it part of the model's forward?")
    a = captured[0]
    t = torch.as_tensor(t)
    bsz = x.shape[0]
    if t.numel() != bsz:
        raise ValueError(f"target must give one scalar per frame ((B,) or (B,1)); "
                         f"got shape {tuple(t.shape)} for B={bsz}")
    t = t.reshape(bsz)
    # Frames are independent in eval mode, so d(sum_b t_b)/dA_b = dt_b/dA_b exactly.
    # autograd.grad w.r.t. A only: no .grad is accumulated on any parameter.
    (grad,) = torch.autograd.grad(t.sum(), a)
    a = a.detach()
    alpha = grad.mean(dim=(2, 3))                              # (B, K)
    cam = torch.einsum("bk,bkhw->bhw", alpha, a)              # (B, h, w)
    up = F.interpolate(cam[:, None], size=out_size, mode="bilinear",
                       align_corners=False)[:, 0]             # (B, H, W)
    return up, cam, alpha, t.detach()


def gradcam_full(model: nn.Module, layer: nn.Module | str | None, frames: Any,
                 target: Callable[[torch.Tensor], torch.Tensor] | None = None, *,
                 batch_size: int = 256, out_size: tuple[int, int] | None = None
                 ) -> GradCAMResult:
    """Signed Grad-CAM maps for a batch of frames, with the intermediate quantities.

    Args:
        model: the network (e.g. ``patrolbook.nets.Actor``).
        layer: module to hook (its forward output is A, shape (B,K,h,w)), a submodule
            name, or ``None`` for ``model.last_conv``.
        frames: (B,H,W,3) uint8 (or float) frames, numpy or torch, as the model takes them.
        target: callable ``frames -> (B,)`` or ``(B,1)`` tensor, the scalar to explain;
            default ``model.pre_tanh`` (the speed decision before tanh). It must run the
            hooked layer exactly once.
        batch_size: frames per forward/backward pass (bounds memory; results do not
            depend on it, frames being independent).
        out_size: (H, W) to upsample to; default ``frames.shape[1:3]``.

    Returns:
        :class:`GradCAMResult` of float32 numpy arrays, raw (unnormalised) values.

    The model is evaluated in eval mode (dropout off, batch norm on running statistics,
    which is what makes frames of a batch independent). Every submodule's train/eval
    flag is restored afterwards, parameters' ``requires_grad`` flags are never touched
    and no parameter gradient is accumulated (``torch.autograd.grad`` is taken w.r.t.
    the captured activation only). The hook is removed after every call, also when the
    target raises. Works under an outer ``torch.no_grad()``.
    """
    layer = _resolve_layer(model, layer)
    if target is None:
        if not hasattr(model, "pre_tanh"):
            raise ValueError("target=None needs model.pre_tanh; pass target=callable")
        target = model.pre_tanh
    x_all = _as_tensor(frames, _model_device(model))
    if x_all.ndim != 4:
        raise ValueError(f"frames must be batched (B,H,W,C), got shape {tuple(x_all.shape)}; "
                         "for one frame use frames[None]")
    if out_size is None:
        out_size = (int(x_all.shape[1]), int(x_all.shape[2]))
    modes = [(m, m.training) for m in model.modules()]
    outs: list[tuple[torch.Tensor, ...]] = []
    try:
        model.eval()
        with torch.enable_grad():
            for s in range(0, x_all.shape[0], batch_size):
                outs.append(_gradcam_chunk(model, layer, x_all[s:s + batch_size],
                                           target, out_size))
    finally:
        for m, was_training in modes:
            m.training = was_training
    if not outs:
        raise ValueError("gradcam: no frames given")
    cat = [torch.cat([o[i] for o in outs]).to("cpu", torch.float32).numpy() for i in range(4)]
    return GradCAMResult(maps=cat[0], maps_lowres=cat[1], alpha=cat[2], target=cat[3])


def gradcam(model: nn.Module, layer: nn.Module | str | None, frames: Any,
            target: Callable[[torch.Tensor], torch.Tensor] | None = None, *,
            batch_size: int = 256) -> np.ndarray:
    """Signed Grad-CAM maps, (B,H,W) float32 numpy at frame resolution, raw values.

    Positive values push the speed decision up, negative values push it down. See
    :func:`gradcam_full` for the arguments and for the feature-resolution maps, channel
    weights and target values; :func:`speed_up` / :func:`slow_down` for the two halves.
    """
    return gradcam_full(model, layer, frames, target, batch_size=batch_size).maps


def speed_up(cam):
    """``relu(map)``: where the image pushes the speed decision up.

    This is the standard Grad-CAM map (ReLU of the weighted sum). The patrol paper does
    not say whether it applies a ReLU.
    """
    return np.maximum(cam, 0) if isinstance(cam, np.ndarray) else torch.relu(cam)


def slow_down(cam):
    """``relu(-map)``: where the image pushes the speed decision down.

    The counterfactual form of Selvaraju et al. (Grad-CAM of the negated target). With a
    single scalar output, people who slow the robot have negative contributions and the
    plain ReLU would remove them. The patrol paper mentions neither the ReLU nor this form.
    """
    return np.maximum(-cam, 0) if isinstance(cam, np.ndarray) else torch.relu(-cam)


# --------------------------------------------------------------------------- display


def shared_vmax(maps, percentile: float | None = None) -> float:
    """One colour scale for a whole figure: max |value| over all maps given.

    ``maps``: an array or a sequence of arrays (signed, speed-up or slow-down maps).
    ``percentile`` (e.g. 99.5) uses that percentile of |value| instead of the max, to
    keep one hot pixel from washing the figure out. Returns 1.0 if everything is zero
    (so an all-zero map shows as zero rather than dividing by zero).
    """
    if isinstance(maps, (list, tuple)):
        vals = np.concatenate([np.abs(np.asarray(m, dtype=np.float64)).ravel() for m in maps])
    else:
        vals = np.abs(np.asarray(maps, dtype=np.float64)).ravel()
    if vals.size == 0:
        return 1.0
    v = float(np.percentile(vals, percentile)) if percentile is not None else float(vals.max())
    return v if v > 0 else 1.0


def _heat_norm(cam: np.ndarray, vmax: float, cmap, signed: bool | None):
    import matplotlib

    if signed is None:
        signed = bool((cam < 0).any())
    if cmap is None:
        cmap = "RdBu_r" if signed else "plasma"
    norm = matplotlib.colors.Normalize(vmin=-vmax if signed else 0.0, vmax=vmax)
    return matplotlib.colormaps[cmap] if isinstance(cmap, str) else cmap, norm


def overlay_rgb(frame, cam, vmax: float, cmap=None, *, signed: bool | None = None,
                alpha: float = 0.85) -> np.ndarray:
    """The picture :func:`overlay` draws: (H, W, 3) float64 RGB in [0, 1].

    The frame is shown in grey (its luma, ``patrolbook.reward.gray``), so the scene adds
    no colour of its own: a pixel is chromatic only where the map is non-zero, and hi-vis
    orange or a red shirt cannot pass for heat. The map's colour (``cmap`` on the fixed
    scale, see :func:`overlay`) is blended over the grey with opacity
    ``alpha * min(|value| / vmax, 1)``: a pixel where the map is zero is exactly the grey
    frame (R = G = B), and weak values stay faint on a scale shared with strong ones.
    ``frame`` is RGB uint8 (H, W, 3); ``cam`` (H, W) of the same size.
    """
    from .reward import gray  # OpenCV's BT.601 luma, the conversion the reward uses

    cam = np.asarray(cam, dtype=np.float64)
    grey = gray(np.asarray(frame)).astype(np.float64)[..., None] / 255.0
    if cam.shape != grey.shape[:2]:
        raise ValueError(f"map {cam.shape} must have the frame's size {grey.shape[:2]}")
    if not vmax > 0:
        raise ValueError(f"vmax must be positive, got {vmax}")
    cmap, norm = _heat_norm(cam, vmax, cmap, signed)
    heat = cmap(norm(cam))[..., :3]
    a = alpha * np.clip(np.abs(cam) / vmax, 0.0, 1.0)[..., None]
    return (1.0 - a) * grey + a * heat


def overlay(ax, frame, cam, vmax: float, cmap=None, *, signed: bool | None = None,
            alpha: float = 0.85, title: str | None = None):
    """Draw :func:`overlay_rgb` on ``ax``; returns a ScalarMappable of the map's colour scale.

    ``vmax`` must be shared by every panel of a figure (:func:`shared_vmax`): the map is
    not normalised per panel. A signed map (``signed=True``, default: any value < 0) is
    shown on [-vmax, vmax] with a diverging colour map (default ``"RdBu_r"``: red speeds
    up, blue slows down); a one-sided map on [0, vmax] (default ``"plasma"``, coloured
    along its whole range, so even a weak value reads as heat, not as a dark object).
    Pass the returned mappable to :func:`add_colorbar`.
    """
    import matplotlib

    cam = np.asarray(cam)
    ax.imshow(overlay_rgb(frame, cam, vmax, cmap, signed=signed, alpha=alpha),
              interpolation="nearest")
    ax.set_xticks([])
    ax.set_yticks([])
    if title is not None:
        ax.set_title(title)
    cmap, norm = _heat_norm(cam, vmax, cmap, signed)
    return matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)


def add_colorbar(fig, im, axes, label: str = "Grad-CAM (raw, du/dA-weighted)", **kwargs):
    """One colour bar for all ``axes`` of a figure drawn with the same ``vmax``.

    The bar shows the map's colours at full opacity; :func:`overlay` blends them over the
    grey frame with an opacity that grows with ``|value|``."""
    kwargs.setdefault("shrink", 0.8)
    return fig.colorbar(im, ax=axes, label=label, **kwargs)


# --------------------------------------------------------------------------- rank statistics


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
    """Re-draw a module's parameters from its initialisation distribution, seeded.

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
    ``["head.4", "head.2", "head.0", "encoder.conv3", ...]``) on top of the layers
    already randomised, with seed ``seed + i``. After each stage the Grad-CAM maps of the
    frames are recomputed and compared with the trained actor's by the per-frame Spearman
    correlation of the absolute signed maps at frame resolution. A faithful explanation
    changes when the weights do: the correlation should fall.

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

    ref = np.abs(maps_of(actor)).reshape(len(frames), -1)
    rnd = copy.deepcopy(actor)
    stages, mean_rho, rhos, n_nan = [], [], [], []
    done: list[str] = []
    for i, name in enumerate(layers_top_down):
        _reinit_module(rnd.get_submodule(name), seed + i)
        done.append(name)
        cur = np.abs(maps_of(rnd)).reshape(len(frames), -1)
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
    """Pooled rank correlation of Δspeed with −(signed mass), over (frame, person) pairs.

    rho: Spearman(delta_speed, -signed_mass); > 0 means the map ranks people like their
        causal effect on the speed (faithful), NaN if either side is constant.
    n_pairs: number of (frame, person) pairs pooled.
    delta_speed, signed_mass: the pooled samples (for plots).
    """

    rho: float
    n_pairs: int
    delta_speed: np.ndarray = field(repr=False)
    signed_mass: np.ndarray = field(repr=False)


def intervention_corr(delta_speed, signed_mass) -> InterventionResult:
    """Rank agreement between the effect of removing a person and the map's verdict.

    Args:
        delta_speed: (n,) ``speed(frame without person) - speed(frame)`` per pair.
        signed_mass: (n,) sum of the *signed* map over that person's mask.

    Sign convention: removing a person who slows the robot raises the speed (Δ > 0), and
    such a person carries negative signed mass. We correlate Δspeed with −(signed mass),
    so a faithful map gives a positive correlation.
    """
    d = np.asarray(delta_speed, dtype=np.float64).ravel()
    m = np.asarray(signed_mass, dtype=np.float64).ravel()
    if d.shape != m.shape:
        raise ValueError(f"delta_speed {d.shape} and signed_mass {m.shape} must match")
    return InterventionResult(rho=spearman(d, -m), n_pairs=int(d.size),
                              delta_speed=d, signed_mass=m)


def _speeds(model, frames, speed_fn) -> np.ndarray:
    if speed_fn is not None:
        return np.asarray(speed_fn(frames), dtype=np.float64).reshape(len(frames))
    modes = [(m, m.training) for m in model.modules()]
    try:
        model.eval()
        with torch.no_grad():
            out = model(_as_tensor(frames, _model_device(model)))
    finally:
        for mod, was_training in modes:
            mod.training = was_training
    return out.detach().cpu().double().numpy().reshape(len(frames))


def intervention_samples(model: nn.Module, layer, frame, people: Iterable[int],
                         render_without: Callable[[int], np.ndarray],
                         person_mask: Callable[[int], np.ndarray] | None = None, *,
                         speed_fn: Callable[[np.ndarray], Any] | None = None,
                         target=None) -> tuple[np.ndarray, np.ndarray]:
    """For one world state: (delta_speed, signed_mass), one entry per person in view.

    Args:
        frame: (H,W,3) the current observation.
        people: indices of the people in view (e.g. ``env.unwrapped.people_in_view()``).
        render_without: ``i -> frame`` with person i removed, same world state
            (e.g. ``lambda i: env.unwrapped.render_frame(exclude=(i,))``).
        person_mask: ``i -> (H,W) bool`` mask of person i in ``frame``, or an
            (n,H,W) bool array aligned with ``people`` (what
            ``env.unwrapped.person_masks()`` returns next to the indices). Default: the
            pixels that change when person i is removed (it includes anti-aliased edges
            and what the person occludes).
        speed_fn: ``(B,H,W,3) frames -> (B,)`` speeds; default the model's output
            (the action in [-1,1], an increasing affine function of the speed in m/s,
            so ranks are the same).
    """
    people = list(people)
    frame = np.asarray(frame)
    if not people:
        return np.zeros(0), np.zeros(0)
    without = np.stack([np.asarray(render_without(i)) for i in people])
    cam = gradcam(model, layer, frame[None], target)[0]
    speeds = _speeds(model, np.concatenate([frame[None], without]), speed_fn)
    delta = speeds[1:] - speeds[0]
    masses = []
    for j, i in enumerate(people):
        if person_mask is None:
            mk = np.any(frame != without[j], axis=-1)
        elif callable(person_mask):
            mk = np.asarray(person_mask(i), dtype=bool)
        else:
            mk = np.asarray(person_mask[j], dtype=bool)
        if mk.shape != cam.shape:
            raise ValueError(f"mask of person {i} has shape {mk.shape}, map {cam.shape}")
        masses.append(float(cam[mk].sum()))
    return delta, np.asarray(masses)


def intervention_rank_corr(model: nn.Module, layer, states: Iterable[tuple], *,
                           speed_fn=None, target=None) -> InterventionResult:
    """Pool :func:`intervention_samples` over world states and rank-correlate.

    ``states`` yields ``(frame, people, render_without, person_mask_or_None)`` tuples
    (see :func:`intervention_samples`). A generator that steps the env works: each state
    is consumed completely (all its callables are called) before the next one is
    requested. Example::

        def states():
            obs, info = env.reset(seed=s)
            u = env.unwrapped
            for _ in range(T):
                ids, masks = u.person_masks()
                yield obs, ids, lambda i: u.render_frame(exclude=(i,)), masks
                obs, *_ = env.step(policy(obs))
    """
    ds, ms = [], []
    for st in states:
        frame, people, render_without = st[0], st[1], st[2]
        person_mask = st[3] if len(st) > 3 else None
        d, m = intervention_samples(model, layer, frame, people, render_without, person_mask,
                                    speed_fn=speed_fn, target=target)
        ds.append(d)
        ms.append(m)
    d = np.concatenate(ds) if ds else np.zeros(0)
    m = np.concatenate(ms) if ms else np.zeros(0)
    return intervention_corr(d, m)


# --------------------------------------------------------------------------- deletion curve


@dataclass
class DeletionCurve:
    """fractions: (steps+1,) share of pixels deleted; speeds: model output after deleting."""

    fractions: np.ndarray
    speeds: np.ndarray


def deletion_curve(model: nn.Module, frame, cam, steps: int = 20, *, baseline=None,
                   seed: int = 0, speed_fn=None) -> DeletionCurve:
    """Delete pixels in order of decreasing ``cam`` value and record the speed output.

    Deleted pixels take the ``baseline`` colour (default: the per-channel median of the
    frame, which on our mostly empty floor is the floor colour). Pixels with equal map
    values (e.g. the zeros of a relu'd map) are deleted in a seeded random order, not in
    raster order. Pass ``slow_down(map)`` and a faithful map makes the speed *rise*
    quickly; ``speed_up(map)`` makes it fall. A random map (``rng.random((H, W))``)
    gives the reference curve to compare against.

    Returns the fractions ``k/steps`` (k = 0..steps) and the model's output (the action,
    or ``speed_fn``'s value) on the frame with ``round(fraction * H * W)`` pixels deleted.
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
    return DeletionCurve(fractions=fractions, speeds=_speeds(model, batch, speed_fn))
