"""Showing Grad-CAM maps: one colour scale per figure, the map over the frame in grey.

Maps are normalised only for display, with one shared scale per figure
(:func:`shared_vmax`): a per-map [0, 1] normalisation would hide saturation.
:func:`overlay` draws a map over the frame in grey, so that every colour in the picture is
the map's and none the scene's. Matplotlib, and OpenCV through ``reward.gray``, are
imported lazily.
"""

from __future__ import annotations

import numpy as np

__all__ = ["shared_vmax", "overlay_rgb", "overlay", "add_colorbar"]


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
    from ..reward import gray  # OpenCV's BT.601 luma, the conversion the reward uses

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
