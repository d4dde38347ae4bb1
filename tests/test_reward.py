import numpy as np
import pytest

from patrolbook.config import PatrolConfig
from patrolbook.reward import entropy, gray, new_fraction, oracle_speed, reward


def _frame(levels: np.ndarray) -> np.ndarray:
    """An RGB frame whose grey value equals `levels` (R = G = B keeps luma exact)."""
    return np.repeat(levels[..., None], 3, axis=2).astype(np.uint8)


def test_entropy_of_a_flat_frame_is_zero():
    assert entropy(_frame(np.full((64, 64), 90))) == 0.0


def test_entropy_of_two_equal_halves_is_one_bit():
    f = np.zeros((64, 64)); f[:, 32:] = 200
    assert entropy(_frame(f)) == pytest.approx(1.0, abs=1e-12)


def test_entropy_of_all_256_levels_equally_often_is_eight_bits():
    f = np.arange(64 * 64).reshape(64, 64) % 256
    assert entropy(_frame(f)) == pytest.approx(8.0, abs=1e-12)


def test_entropy_of_a_known_distribution():
    # p = (1/2, 1/4, 1/4): H = 1.5 bits
    f = np.zeros((4, 16)); f[2] = 100; f[3] = 200
    assert entropy(_frame(f)) == pytest.approx(1.5, abs=1e-12)


def test_gray_uses_bt601_luma():
    f = np.zeros((1, 3, 3), np.uint8); f[0, 0, 0] = 255; f[0, 1, 1] = 255; f[0, 2, 2] = 255
    np.testing.assert_array_equal(gray(f)[0], [76, 150, 29])  # round(255 * .299, .587, .114)


def test_gray_refuses_non_rgb():
    with pytest.raises(ValueError, match="RGB uint8"):
        gray(np.zeros((8, 8), np.uint8))


def test_reward_is_minus_the_gap_of_eq2():
    cfg = PatrolConfig()
    e_f, v = 1.2, 0.8
    gained = e_f * v / (cfg.fps * cfg.w_fov)
    assert reward(e_f, v, cfg.e_d, cfg.fps, cfg.w_fov) == pytest.approx(-abs(cfg.e_d - gained))
    assert new_fraction(2.0, 10.0, 4.0) == pytest.approx(0.05)
    assert reward(e_f, v, cfg.e_d, cfg.fps, cfg.w_fov) < 0


def test_oracle_speed_earns_zero_where_not_clipped():
    cfg = PatrolConfig()
    for e_f in (0.4, 0.9, 1.5):
        v = oracle_speed(e_f, cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
        assert cfg.v_min < v < cfg.v_max
        assert v == pytest.approx(cfg.e_d * cfg.fps * cfg.w_fov / e_f)
        assert reward(e_f, v, cfg.e_d, cfg.fps, cfg.w_fov) == pytest.approx(0.0, abs=1e-15)
        # and it is the best speed: any other speed earns less
        for dv in (-0.05, 0.05):
            assert reward(e_f, v + dv, cfg.e_d, cfg.fps, cfg.w_fov) < 0


def test_oracle_speed_clips_and_handles_blank_frames():
    cfg = PatrolConfig()
    args = (cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
    assert oracle_speed(0.0, *args) == cfg.v_max
    assert oracle_speed(0.01, *args) == cfg.v_max
    assert oracle_speed(100.0, *args) == cfg.v_min
    v = oracle_speed(np.array([0.0, 0.5, 100.0]), *args)
    np.testing.assert_allclose(v, [cfg.v_max, cfg.e_d * 40 / 0.5, cfg.v_min])


def test_oracle_speed_of_float32_entropies_is_computed_in_float64():
    cfg = PatrolConfig()
    args = (cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
    e_f = np.array([0.3, 0.7, 1.3], dtype=np.float32)
    v = oracle_speed(e_f, *args)
    assert v.dtype == np.float64
    np.testing.assert_array_equal(v, [oracle_speed(float(e), *args) for e in e_f])


def test_oracle_speed_of_a_numpy_scalar_is_a_python_float():
    cfg = PatrolConfig()
    args = (cfg.e_d, cfg.fps, cfg.w_fov, cfg.v_min, cfg.v_max)
    v = oracle_speed(np.float32(0.5), *args)             # not a float: the array path
    assert type(v) is float and v == pytest.approx(cfg.e_d * cfg.fps * cfg.w_fov / 0.5)


def test_entropy_counts_a_grey_level_held_by_one_pixel():
    f = np.full((64, 64), 90)
    f[3, 5] = 200
    p = 1 / 4096
    assert entropy(_frame(f)) == pytest.approx(-(p * np.log2(p) + (1 - p) * np.log2(1 - p)),
                                               rel=1e-12)
