"""Image entropy, the paper's Eq. 2 (as a cost), and the per-frame oracle speed. numpy + cv2.

Names follow the math: `e_f` is the entropy of a frame in bits, `e_d` the desired
information per frame, `v` the speed in m/s, `fps` the frame rate and `w_fov` the
footprint's length along the rail in metres.
"""

from __future__ import annotations

import cv2
import numpy as np


def gray(frame: np.ndarray) -> np.ndarray:
    """Grayscale of an RGB uint8 frame: OpenCV's ITU-R BT.601 luma, Y = .299 R + .587 G + .114 B.

    OpenCV rounds in fixed point, so Y is an integer 0..255 and each frame has a 256-bin
    histogram. This is the one conversion the book uses.
    """
    if frame.dtype != np.uint8 or frame.ndim != 3 or frame.shape[2] != 3:
        raise ValueError(f"expected an RGB uint8 frame (H, W, 3), got {frame.dtype} {frame.shape}")
    return cv2.cvtColor(frame, cv2.COLOR_RGB2GRAY)


def entropy(frame: np.ndarray) -> float:
    """Shannon entropy E_f = -sum_i p_i log2 p_i of the frame's grey-level histogram, bits."""
    hist = cv2.calcHist([gray(frame)], [0], None, [256], [0, 256]).ravel()
    p = hist[hist > 0].astype(np.float64)  # calcHist counts in float32: widen before dividing
    p /= p.sum()
    return float(-(p * np.log2(p)).sum())


def new_fraction(v, fps: float, w_fov: float):
    """Share of the footprint that is new in the next frame: (v / fps) / w_fov."""
    return v / (fps * w_fov)


def reward(e_f, v, e_d: float, fps: float, w_fov: float):
    """The reward to maximise, Eq. 2's distance negated: r = -|E_d - E_f * v / (fps * w_fov)|."""
    return -abs(e_d - e_f * new_fraction(v, fps, w_fov))  # abs: works on floats and arrays


def oracle_speed(e_f, e_d: float, fps: float, w_fov: float, v_min: float, v_max: float):
    """Per-frame optimum v* = E_d * fps * w_fov / E_f, clipped to [v_min, v_max].

    Where it is not clipped, acting at v* gains exactly E_d and earns reward 0. A blank
    frame (E_f = 0) carries no information at any speed: drive at v_max.
    """
    if isinstance(e_f, float):  # the per-step path: plain floats, no array overhead
        return min(max(e_d * fps * w_fov / e_f, v_min), v_max) if e_f > 0 else v_max
    e_f = np.asarray(e_f, dtype=np.float64)
    with np.errstate(divide="ignore"):
        v = np.where(e_f > 0, e_d * fps * w_fov / np.where(e_f > 0, e_f, 1.0), np.inf)
    v = np.clip(v, v_min, v_max)
    return float(v) if v.ndim == 0 else v
