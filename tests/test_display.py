"""The Grad-CAM overlay: the scene is drawn in grey, so every colour in it is the map's."""

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from patrolbook import camera  # noqa: E402
from patrolbook import gradcam  # noqa: E402
from patrolbook.reward import gray  # noqa: E402

# every colour a camera frame can hold: floor, lanes, clothes and heads
SCENE = np.array([camera.FLOOR, camera.LANE, *camera.WORKER_VEST, *camera.VISITOR_SHIRT,
                  *camera.HEAD], np.uint8)


def chroma(rgb):
    return rgb.max(axis=-1) - rgb.min(axis=-1)


def scene_frame():
    """A 2 x n frame of every scene colour (row 0 gets heat, row 1 none)."""
    return np.repeat(SCENE[None], 2, axis=0)


@pytest.mark.parametrize("signed", [False, True])
def test_zero_map_shows_the_frame_in_grey(signed):
    frame = scene_frame()
    cam = np.zeros(frame.shape[:2])
    n = frame.shape[1]
    cam[0] = np.linspace(0.05, 1, n) * (np.resize([1, -1], n) if signed else 1)
    rgb = gradcam.overlay_rgb(frame, cam, vmax=1.0, signed=signed)
    assert rgb.shape == frame.shape and rgb.min() >= 0 and rgb.max() <= 1
    # no heat: exactly the frame's luma, grey (R = G = B), the hi-vis vest included
    np.testing.assert_array_equal(rgb[1], np.repeat(gray(frame)[1, :, None] / 255.0, 3, axis=1))
    assert (chroma(rgb[1]) == 0).all()
    # heat: every pixel coloured
    assert (chroma(rgb[0]) > 0).all()


def test_opacity_grows_with_the_value_on_the_shared_scale():
    frame = np.full((1, 4, 3), 128, np.uint8)
    cam = np.array([[0.0, 0.25, 0.5, 2.0]])          # 2.0 > vmax: clipped to full strength
    rgb = gradcam.overlay_rgb(frame, cam, vmax=1.0, cmap="Reds", alpha=0.8)
    heat = plt.get_cmap("Reds")(np.clip(cam, 0, 1))[..., :3]
    a = 0.8 * np.clip(cam, 0, 1)[..., None]
    np.testing.assert_allclose(rgb, (1 - a) * 128 / 255 + a * heat)


def test_overlay_draws_the_composite_and_returns_its_scale():
    frame = scene_frame()
    cam = np.zeros(frame.shape[:2])
    cam[0, 3] = -2.0
    fig, ax = plt.subplots()
    sm = gradcam.overlay(ax, frame, cam, 4.0)
    assert sm.get_clim() == (-4.0, 4.0) and sm.get_cmap().name == "RdBu_r"
    np.testing.assert_array_equal(ax.get_images()[0].get_array(), gradcam.overlay_rgb(frame, cam, 4.0))
    gradcam.add_colorbar(fig, sm, ax)
    plt.close(fig)


def test_overlay_rgb_refuses_bad_input():
    frame = scene_frame()
    with pytest.raises(ValueError, match="frame's size"):
        gradcam.overlay_rgb(frame, np.zeros((3, 3)), 1.0)
    with pytest.raises(ValueError, match="vmax"):
        gradcam.overlay_rgb(frame, np.zeros(frame.shape[:2]), 0.0)
    with pytest.raises(ValueError, match="RGB uint8"):
        gradcam.overlay_rgb(frame.astype(np.float32), np.zeros(frame.shape[:2]), 1.0)
