"""The physical patrol, PatrolAisle-v1: bounded acceleration, Dict observation; v0 untouched."""

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest

import patrolbook
from patrolbook.config import PatrolConfig
from patrolbook.env import accelerate, speed_to_action
from patrolbook.reward import entropy, reward

CFG = PatrolConfig()
STEP = CFG.a_max / CFG.fps


def act(v_cmd, cfg=CFG):
    return np.array([speed_to_action(v_cmd, cfg)])


@pytest.fixture
def env():
    e = gym.make(patrolbook.ENV_ID_V1)
    yield e
    e.close()


def test_dict_observation_image_and_speed(env):
    assert env.observation_space == gym.spaces.Dict({
        "image": gym.spaces.Box(0, 255, (64, 64, 3), np.uint8),
        "speed": gym.spaces.Box(CFG.v_min, CFG.v_max, (1,), np.float32)})
    assert env.action_space == gym.spaces.Box(-1, 1, (1,), np.float32)
    obs, info = env.reset(seed=3)
    assert set(obs) == {"image", "speed"}
    assert obs["image"].dtype == np.uint8 and obs["speed"].dtype == np.float32
    assert entropy(obs["image"]) == info["entropy"]


def test_episode_starts_at_v_min_and_info_extends_v0s(env):
    obs, info = env.reset(seed=5)
    assert obs["speed"][0] == CFG.v_min and info["speed"] == CFG.v_min
    assert info["commanded_speed"] == CFG.v_min
    v0 = gym.make(patrolbook.ENV_ID)
    img0, info0 = v0.reset(seed=5)
    np.testing.assert_array_equal(obs["image"], img0)  # the same episode, the same camera
    assert set(info) == set(info0) | {"commanded_speed"}
    for k in ("entropy", "oracle_speed", "position", "direction"):
        assert info[k] == info0[k]


def test_speed_moves_by_at_most_a_max_per_second_toward_the_command(env):
    _, info = env.reset(seed=0)
    expected = CFG.v_min
    for v_cmd in [CFG.v_max] * 5 + [0.3] * 3 + [expected + 0.01]:
        before = info
        _, r, terminated, truncated, info = env.step(act(v_cmd))
        expected = expected + min(max(v_cmd - expected, -STEP), STEP)
        assert info["speed"] == pytest.approx(expected, abs=1e-12)
        assert info["commanded_speed"] == pytest.approx(v_cmd, abs=1e-12)
        # Eq. 2 scores the new speed on the frame it was chosen on; then the robot moves it
        assert r == pytest.approx(float(reward(before["entropy"], info["speed"], CFG.e_d,
                                               CFG.fps, CFG.w_fov)), abs=1e-15)
        assert info["position"] - before["position"] == pytest.approx(info["speed"] / CFG.fps)
        assert not terminated and not truncated
    assert info["speed"] < CFG.v_max  # 5 frames at 0.05 m/s per frame cannot reach v_max


def test_accelerate_is_the_clipped_step():
    assert accelerate(1.0, 2.0, CFG) == pytest.approx(1.0 + STEP)
    assert accelerate(1.0, 0.0, CFG) == pytest.approx(1.0 - STEP)
    assert accelerate(1.0, 1.0 + STEP / 2, CFG) == pytest.approx(1.0 + STEP / 2)
    fast = CFG.replace(a_max=100.0)
    assert accelerate(0.25, 2.0, fast) == 2.0


def test_reversal_keeps_the_speed_magnitude(env):
    _, info = env.reset(seed=1)
    x_max = CFG.aisle_length - CFG.w_fov / 2
    for _ in range(CFG.horizon):
        before = info
        _, _, _, truncated, info = env.step(act(CFG.v_max))
        if info["direction"] != before["direction"]:
            break
    else:
        pytest.fail("the robot never reached the end of the aisle")
    assert before["speed"] == info["speed"] == CFG.v_max  # no braking at the turn
    assert info["position"] == pytest.approx(2 * x_max - (before["position"] + CFG.v_max / CFG.fps))
    _, _, _, _, after = env.step(act(CFG.v_max))
    assert after["position"] == pytest.approx(info["position"] - CFG.v_max / CFG.fps)


def test_overrides_and_a_max_validation():
    env = gym.make(patrolbook.ENV_ID_V1, a_max=1.0, horizon=3)
    assert env.unwrapped.cfg.a_max == 1.0
    env.reset(seed=0)
    _, _, _, _, info = env.step(act(CFG.v_max))
    assert info["speed"] == pytest.approx(CFG.v_min + 0.1)
    for bad in (0.0, -1.0, math.nan, math.inf, "1"):
        with pytest.raises(ValueError, match="a_max"):
            PatrolConfig(a_max=bad)


def test_truncated_at_the_horizon_never_terminated():
    env = gym.make(patrolbook.ENV_ID_V1, horizon=4)
    env.reset(seed=0)
    flags = [env.step(act(1.0))[2:4] for _ in range(4)]
    assert flags == [(False, False)] * 3 + [(False, True)]


def test_making_v0_warns_nothing():
    """gymnasium calls v0 "out of date" once v1 exists; patrolbook silences that for v0."""
    code = ("import warnings; warnings.simplefilter('default'); import gymnasium as gym; "
            "import patrolbook; gym.make(patrolbook.ENV_ID)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "out of date" not in out.stderr


def test_v0_is_unchanged_and_ignores_a_max():
    assert gym.spec(patrolbook.ENV_ID).entry_point == "patrolbook.env:PatrolAisleEnv"
    env = gym.make(patrolbook.ENV_ID)
    assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    _, info = env.reset(seed=0)
    assert info["speed"] == 0.0 and "commanded_speed" not in info
    _, _, _, _, info = env.step(act(CFG.v_max))
    assert info["speed"] == CFG.v_max  # v0 sets any command at once
    runs = []
    for a_max in (0.5, 0.05):
        e = gym.make(patrolbook.ENV_ID, a_max=a_max)
        obs, _ = e.reset(seed=7)
        rng = np.random.default_rng(0)
        runs.append([e.step(rng.uniform(-1, 1, 1).astype(np.float32))[1] for _ in range(30)])
    assert runs[0] == runs[1]


def test_v1_same_seed_bit_identical():
    def episode():
        e = gym.make(patrolbook.ENV_ID_V1, horizon=20)
        obs, _ = e.reset(seed=11)
        rng = np.random.default_rng(1)
        out = []
        for _ in range(20):
            obs, r, _, _, info = e.step(rng.uniform(-1, 1, 1).astype(np.float32))
            out.append((r, info["speed"], obs["image"].tobytes()))
        return out
    assert episode() == episode()


def test_step_before_reset_says_so(env):
    with pytest.raises(RuntimeError, match="call reset"):
        env.unwrapped.step(act(1.0))


def test_speed_to_action_is_float64_for_the_observations_float32_speed():
    """The observation carries the speed as float32; its action is computed in float64."""
    from patrolbook.env import action_to_speed
    v = np.float32(1.3)
    a = speed_to_action(v, CFG)
    want = 2 * (float(v) - CFG.v_min) / (CFG.v_max - CFG.v_min) - 1
    assert a.dtype == np.float64 and a == pytest.approx(want, abs=1e-15)
    assert action_to_speed(float(a), CFG) == pytest.approx(float(v), abs=1e-15)
