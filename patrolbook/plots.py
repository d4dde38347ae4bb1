"""Figure helpers shared by the chapters: crowd zones, speed profiles, the paper's Fig. 4.

Everything here draws on axes it is given (or on a figure it returns) and computes
nothing that a chapter reports: the numbers come from ``baselines.Rollout`` and
``gradcam``. matplotlib is imported when a figure is drawn; ``fig4`` also needs torch
(through ``gradcam``), ``patrol_animation`` OpenCV and Pillow.

- :func:`shade_zones` shades the crowd zones of an episode along the rail;
- :func:`speed_profile` draws the agent's and the oracle's speed against the position;
- :func:`fig4` rebuilds the paper's Fig. 4: the speed profile along one patrol with the
  sampled locations marked, and for each location the camera frame, its entropy, the
  agent's and the oracle's speed, and the Grad-CAM overlays of both directions on one
  shared colour scale;
- :func:`patrol_animation` writes an animated GIF of a patrol (aisle, camera, speed).
"""

from __future__ import annotations

import numpy as np

__all__ = ["ZONE_COLOUR", "shade_zones", "speed_profile", "fig4", "patrol_animation"]

ZONE_COLOUR = "tab:orange"


def shade_zones(ax, zones, label: str | None = "crowd zone", colour: str = ZONE_COLOUR,
                alpha: float = 0.15) -> None:
    """Shade each crowd zone ``(start_m, end_m)`` as a vertical band (one legend entry)."""
    for i, (x0, x1) in enumerate(zones):
        ax.axvspan(x0, x1, color=colour, alpha=alpha, lw=0, label=label if i == 0 else None)


def speed_profile(ax, rollout, marks=(), zones=None, v_range=None, agent_label="agent"):
    """Agent and oracle speed (m/s) against the position along the rail (m).

    ``rollout``: a ``baselines.Rollout`` (its ``speeds``, ``oracle_speeds``, ``positions``);
    ``marks``: step indices to mark and number 1..n; ``zones``: crowd zones to shade
    (default ``rollout.zones``); ``v_range``: (v_min, v_max) drawn as dotted lines.
    """
    x = np.asarray(rollout.positions)
    shade_zones(ax, rollout.zones if zones is None else zones)
    ax.plot(x, rollout.oracle_speeds, color="0.45", lw=1.0, label="oracle $v^*$")
    ax.plot(x, rollout.speeds, color="tab:blue", lw=1.4, label=agent_label)
    if v_range is not None:
        for v in v_range:
            ax.axhline(v, color="0.6", ls=":", lw=0.8)
    for n, t in enumerate(marks, start=1):
        ax.plot(x[t], rollout.speeds[t], "o", color="tab:red", ms=6, zorder=5)
        ax.annotate(str(n), (x[t], rollout.speeds[t]), textcoords="offset points",
                    xytext=(0, 7), ha="center", fontsize=9, color="tab:red")
    ax.set_xlabel("position along the rail (m)")
    ax.set_ylabel("speed (m/s)")
    return ax


def fig4(rollout, marks, maps, vmax: float, v_range=None, title: str | None = None):
    """The paper's Fig. 4, rebuilt: a speed profile above one column per location.

    Args:
        rollout: a ``baselines.Rollout`` with ``frames`` (``keep_frames=True``).
        marks: the step indices of the locations (one column each).
        maps: (len(marks), H, W) signed Grad-CAM maps of those frames.
        vmax: the one colour scale of every overlay (``gradcam.shared_vmax``).

    Rows: the speed profile (spanning all columns); the camera frame, titled with its
    entropy and the agent's / oracle's speed; the speed-up map ``relu(map)``; the
    slow-down map ``relu(-map)``. Returns ``(fig, axes)`` with ``axes`` a dict of
    ``"profile"`` and the lists ``"frame"``, ``"up"``, ``"down"``.
    """
    import matplotlib.pyplot as plt

    from .gradcam import add_colorbar, overlay, slow_down, speed_up

    n = len(marks)
    if len(maps) != n:
        raise ValueError(f"need one map per location: {len(maps)} maps for {n} locations")
    if rollout.frames is None:
        raise ValueError("the rollout has no frames: record it with keep_frames=True")
    fig = plt.figure(figsize=(1.75 * n + 1.2, 8.8))
    outer = fig.add_gridspec(2, 1, height_ratios=[1.25, 3], hspace=0.28)
    gs = outer[1].subgridspec(3, n, hspace=0.12, wspace=0.08)
    ax_p = fig.add_subplot(outer[0])
    speed_profile(ax_p, rollout, marks=marks, v_range=v_range)
    ax_p.legend(loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize=8, ncol=3, frameon=False)
    axes = {"profile": ax_p, "frame": [], "up": [], "down": []}
    im = None
    for j, t in enumerate(marks):
        frame = rollout.frames[t]
        ax_f = fig.add_subplot(gs[0, j])
        ax_f.imshow(frame, interpolation="nearest")
        ax_f.set_xticks([])
        ax_f.set_yticks([])
        ax_f.set_title(f"{j + 1}: $E_f$ {rollout.entropies[t]:.2f} bit\n"
                       f"v {rollout.speeds[t]:.2f} | $v^*$ {rollout.oracle_speeds[t]:.2f}",
                       fontsize=8)
        ax_u = fig.add_subplot(gs[1, j])
        overlay(ax_u, frame, speed_up(maps[j]), vmax)
        ax_d = fig.add_subplot(gs[2, j])
        im = overlay(ax_d, frame, slow_down(maps[j]), vmax)
        axes["frame"].append(ax_f)
        axes["up"].append(ax_u)
        axes["down"].append(ax_d)
    axes["up"][0].set_ylabel("speed-up")
    axes["down"][0].set_ylabel("slow-down")
    axes["frame"][0].set_ylabel("camera")
    add_colorbar(fig, im, axes["frame"] + axes["up"] + axes["down"],
                 label="Grad-CAM (raw, shared scale)", shrink=0.6, pad=0.01)
    if title:
        fig.suptitle(title)
    return fig, axes



def patrol_animation(path, rollout, overviews, steps, fps: int = 10, dpi: int = 80,
                     title: str | None = None) -> int:
    """Write an animated GIF of a patrol: the aisle from above, the camera frame and the
    speed trace of the agent, with the oracle's drawn over it in a thin dark grey (visible
    where the two coincide), up to the current step.

    ``overviews[i]`` is ``env.render()`` (the aisle from above) at step ``steps[i]`` of
    ``rollout`` (which needs ``frames``). The layout (axes, labels, zones, legend) is drawn
    once with matplotlib; each GIF frame then pastes the two images into their axes and
    draws both speed traces up to its step with OpenCV, which is fast and deterministic.
    Returns the number of bytes written.
    """
    import cv2
    import matplotlib
    from PIL import Image

    steps = list(steps)
    if len(overviews) != len(steps):
        raise ValueError(f"{len(overviews)} overviews for {len(steps)} steps")
    if rollout.frames is None:
        raise ValueError("the rollout has no frames: record it with keep_frames=True")
    base, box_o, box_f, pts, pts_o = _animation_layout(rollout, overviews[0], steps[0], dpi,
                                                       title)
    colour = tuple(int(255 * c) for c in matplotlib.colors.to_rgb("tab:blue"))
    out = []
    for i, t in enumerate(steps):
        img = base.copy()
        _paste(img, box_o, overviews[i], cv2.INTER_AREA)
        _paste(img, box_f, rollout.frames[t], cv2.INTER_NEAREST)
        if t > 0:
            cv2.polylines(img, [pts[:t + 1]], False, colour, 2, cv2.LINE_AA, 4)
            cv2.polylines(img, [pts_o[:t + 1]], False, (60, 60, 60), 1, cv2.LINE_AA, 4)
        cv2.circle(img, tuple(int(v) for v in pts[t]), 4 * 16, (214, 39, 40), -1, cv2.LINE_AA, 4)
        out.append(Image.fromarray(img).quantize(colors=64, method=Image.Quantize.MEDIANCUT,
                                                 dither=Image.Dither.NONE))
    out[0].save(path, save_all=True, append_images=out[1:], duration=int(1000 / fps), loop=0)
    from pathlib import Path
    return Path(path).stat().st_size


def _animation_layout(rollout, overview, t0: int, dpi: int, title: str | None):
    """The GIF's still parts, drawn once: (RGB background, the overview's and the frame's
    pixel boxes, the agent's and the oracle's traces as cv2 points with 4 fractional bits)."""
    import matplotlib.pyplot as plt

    x = np.asarray(rollout.positions)
    fig = plt.figure(figsize=(8.0, 3.7), dpi=dpi)
    gs = fig.add_gridspec(2, 2, height_ratios=[1, 1.7], width_ratios=[1, 3.3],
                          hspace=0.3, wspace=0.22, left=0.02, right=0.98, top=0.92, bottom=0.13)
    ax_o = fig.add_subplot(gs[0, :])
    ax_f = fig.add_subplot(gs[1, 0])
    ax_s = fig.add_subplot(gs[1, 1])
    im_o = ax_o.imshow(overview, interpolation="nearest")
    im_f = ax_f.imshow(rollout.frames[t0], interpolation="nearest")
    for ax in (ax_o, ax_f):
        ax.set_xticks([])
        ax.set_yticks([])
    ax_o.set_title(title or "the aisle from above: people, crowd zones, robot and footprint",
                   fontsize=9)
    ax_f.set_title("camera frame", fontsize=9)
    shade_zones(ax_s, rollout.zones)
    ax_s.plot([], [], color="0.24", lw=1.0, label="oracle $v^*$")
    ax_s.plot([], [], color="tab:blue", lw=1.4, label="agent")
    lo = min(rollout.speeds.min(), rollout.oracle_speeds.min())
    hi = max(rollout.speeds.max(), rollout.oracle_speeds.max())
    ax_s.set_xlim(x.min() - 0.5, x.max() + 0.5)
    ax_s.set_ylim(lo - 0.1, hi + 0.25)
    ax_s.set_xlabel("position along the rail (m)", fontsize=8)
    ax_s.set_ylabel("speed (m/s)", fontsize=8)
    ax_s.tick_params(labelsize=7)
    ax_s.legend(loc="lower center", bbox_to_anchor=(0.5, 1.0), fontsize=7, ncol=3,
                frameon=False)  # above the axes: the traces never run under it
    fig.canvas.draw()
    base = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
    H = base.shape[0]

    def pixels(v):  # data (x, v) -> pixel (col, row) with 4 fractional bits, for cv2
        p = ax_s.transData.transform(np.c_[x, v])
        return np.round(np.c_[p[:, 0], H - p[:, 1]] * 16).astype(np.int32)

    layout = (base, _pixel_box(im_o, H), _pixel_box(im_f, H), pixels(rollout.speeds),
              pixels(rollout.oracle_speeds))
    plt.close(fig)
    return layout


def _pixel_box(im, H: int) -> tuple[slice, slice]:
    """The rows and columns of the figure's pixels an AxesImage covers."""
    (c0, r1), (c1, r0) = im.axes.transData.transform(
        [[im.get_extent()[0], im.get_extent()[2]], [im.get_extent()[1], im.get_extent()[3]]])
    r0, r1 = H - r0, H - r1
    return slice(int(round(r0)), int(round(r1))), slice(int(round(c0)), int(round(c1)))


def _paste(img, box: tuple[slice, slice], src, interp) -> None:
    import cv2

    rows, cols = box
    h, w = rows.stop - rows.start, cols.stop - cols.start
    img[rows, cols] = cv2.resize(np.ascontiguousarray(src), (w, h), interpolation=interp)
