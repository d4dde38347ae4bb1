import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import patrolbook
from patrolbook.baselines import (best_constant_speed, constant_policy, oracle_policy,
                                  random_policy, rollout, speed_grid)
from patrolbook.config import PatrolConfig
from patrolbook.env import action_to_speed, speed_to_action
from patrolbook.reward import entropy


@pytest.fixture
def env():
    e = gym.make(patrolbook.ENV_ID)
    yield e
    e.close()


@pytest.mark.parametrize("env_id", [patrolbook.ENV_ID, patrolbook.ENV_ID_V1])
def test_check_env_passes_without_warnings(env_id):
    env = gym.make(env_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env.unwrapped)


def test_registration_adds_no_time_limit():
    spec = gym.spec(patrolbook.ENV_ID)
    assert spec.max_episode_steps is None
    env = gym.make(patrolbook.ENV_ID, horizon=7)
    env.reset(seed=0)
    n, truncated, terminated = 0, False, False
    while not truncated:
        _, _, terminated, truncated, _ = env.step(np.zeros(1, np.float32))
        n += 1
        assert terminated is False and isinstance(truncated, bool)
    assert n == 7


def test_spaces(env):
    assert env.observation_space == gym.spaces.Box(0, 255, (64, 64, 3), np.uint8)
    assert env.action_space == gym.spaces.Box(-1, 1, (1,), np.float32)


def test_overrides_reach_the_config():
    env = gym.make(patrolbook.ENV_ID, fps=5.0, frame_size=32)
    assert env.unwrapped.cfg.fps == 5.0
    assert env.observation_space.shape == (32, 32, 3)
    with pytest.raises(ValueError, match="fps"):
        gym.make(patrolbook.ENV_ID, fps=-1.0)


def test_action_maps_linearly_to_speed():
    cfg = PatrolConfig()
    assert action_to_speed(-1, cfg) == cfg.v_min and action_to_speed(1, cfg) == cfg.v_max
    assert action_to_speed(0, cfg) == pytest.approx((cfg.v_min + cfg.v_max) / 2)
    np.testing.assert_allclose(speed_to_action(action_to_speed(0.3, cfg), cfg), 0.3)


def test_info_and_reward_are_consistent(env):
    obs, info = env.reset(seed=4)
    assert info["speed"] == 0.0 and info["entropy"] == entropy(obs)
    cfg = env.unwrapped.cfg
    for a in (-1.0, 0.2, 1.0):
        e_f = info["entropy"]
        obs, r, _, _, info = env.step(np.array([a], np.float32))
        v = float(action_to_speed(a, cfg))
        assert info["speed"] == pytest.approx(v)
        assert r == pytest.approx(-abs(cfg.e_d - e_f * v / (cfg.fps * cfg.w_fov)))
        assert info["entropy"] == entropy(obs)
        assert set(info) >= {"entropy", "speed", "oracle_speed", "position"}


def test_out_of_range_actions_are_clipped(env):
    env.reset(seed=0)
    _, _, _, _, info = env.step(np.array([7.0], np.float32))
    assert info["speed"] == env.unwrapped.cfg.v_max
    _, _, _, _, info = env.step(np.array([-3.0], np.float32))
    assert info["speed"] == env.unwrapped.cfg.v_min


@pytest.mark.parametrize("bad, message", [
    (np.array([np.nan], np.float32), "finite"), (np.array([np.inf]), "finite"),
    (np.array([-np.inf]), "finite"), (np.zeros(2), "shape"), (np.zeros((1, 1)), "shape"),
    ("fast", "action"), (None, "action"),
])
def test_bad_actions_raise_clear_errors(env, bad, message):
    env.reset(seed=0)
    with pytest.raises(ValueError, match=message):
        env.unwrapped.step(bad)


def test_same_seed_bit_identical_other_seed_other_crowd():
    def run(seed):
        env = gym.make(patrolbook.ENV_ID)
        obs, _ = env.reset(seed=seed)
        rng = np.random.default_rng(0)
        frames, rewards = [obs], []
        for _ in range(150):
            obs, r, _, _, _ = env.step(rng.uniform(-1, 1, 1).astype(np.float32))
            frames.append(obs); rewards.append(r)
        return np.stack(frames), np.array(rewards), env.unwrapped.people_positions().copy(), \
            env.unwrapped.crowd_zones

    a, b, c = run(11), run(11), run(12)
    for x, y in zip(a[:3], b[:3]):
        np.testing.assert_array_equal(x, y)
    assert a[3] == b[3]
    assert a[3] != c[3] and not np.array_equal(a[0], c[0])


def test_ground_truth_is_reachable_and_consistent(env):
    env.reset(seed=2)
    u = env.unwrapped
    for _ in range(400):
        if len(u.people_in_view()) >= 3:
            break
        env.step(np.array([-0.5], np.float32))
    idx = u.people_in_view()
    assert len(idx) >= 3
    mask = u.people_mask()
    assert mask.shape == (64, 64) and mask.dtype == bool and mask.any()
    ids, masks = u.person_masks()
    np.testing.assert_array_equal(ids, idx)
    np.testing.assert_array_equal(masks.any(axis=0), mask)
    frame = u.render_frame()
    np.testing.assert_array_equal(frame, u.camera.frame(u.world))
    # removing everyone in view leaves the empty floor: its entropy is the floor's
    empty = u.render_frame(exclude=idx)
    assert entropy(empty) < entropy(frame)
    assert not np.array_equal(empty[mask], frame[mask])
    np.testing.assert_array_equal(empty[~mask & ~_halo(mask)], frame[~mask & ~_halo(mask)])
    zones = u.crowd_zones
    assert len(zones) == u.cfg.n_zones and all(b - a == pytest.approx(u.cfg.zone_length) for a, b in zones)
    assert u.people_positions().shape == (u.world.n_people, 2)


def _halo(mask, width=2):
    """Pixels within `width` of the mask, where anti-aliased edges may lie."""
    m = np.pad(mask, width)
    out = np.zeros_like(mask)
    n = mask.shape[0]
    for dy in range(-width, width + 1):
        for dx in range(-width, width + 1):
            out |= m[width + dy:width + dy + n, width + dx:width + dx + n]
    return out & ~mask


def test_overview_render():
    env = gym.make(patrolbook.ENV_ID, render_mode="rgb_array")
    env.reset(seed=0)
    img = env.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[1] > img.shape[0]


def test_oracle_beats_constant_and_random_on_the_same_seeds(env):
    cfg = env.unwrapped.cfg
    seeds = [100_000, 100_001]
    oracle = np.mean([rollout(env, oracle_policy(cfg), s).ret for s in seeds])
    const = np.mean([rollout(env, constant_policy(1.0, cfg), s).ret for s in seeds])
    rand = np.mean([rollout(env, random_policy(s), s).ret for s in seeds])
    assert oracle > const and oracle > rand
    ro = rollout(env, oracle_policy(cfg), seeds[0])
    unclipped = (ro.oracle_speeds > cfg.v_min) & (ro.oracle_speeds < cfg.v_max)
    # exact up to the float32 action: rewards are ~1e-2 in size, the residue ~1e-9
    np.testing.assert_allclose(ro.rewards[unclipped], 0.0, atol=1e-8)
    np.testing.assert_allclose(ro.speeds, ro.oracle_speeds, rtol=1e-6)


def test_best_constant_speed_grid_search():
    cfg = PatrolConfig(horizon=60)
    grid = speed_grid(cfg)
    assert grid[0] == cfg.v_min and grid[-1] == cfg.v_max
    np.testing.assert_allclose(np.diff(grid), 0.05)
    # Known answers. With E_d above the most any frame can give at v_max (8 bits x
    # v_max / (fps w_fov) = 0.4 bit) every frame is under-informed, the reward rises with
    # v and the best constant speed is v_max; with E_d below the least any frame gives at
    # v_min (the empty floor's 0.2 bit x v_min / (fps w_fov) = 1.25e-3 bit) it falls with
    # v and the best is v_min.
    assert 8 * cfg.v_max / (cfg.fps * cfg.w_fov) < 1.0
    v, grid, returns = best_constant_speed(cfg.replace(e_d=1.0), seeds=[1, 2], step=0.25)
    assert v == cfg.v_max and np.all(np.diff(returns) > 0)
    assert grid[0] == cfg.v_min and grid[-1] == cfg.v_max and len(returns) == len(grid)
    v, _, returns = best_constant_speed(cfg.replace(e_d=1e-5), seeds=[1, 2], step=0.25)
    assert v == cfg.v_min and np.all(np.diff(returns) < 0)
    with pytest.raises(ValueError, match="100,000"):
        best_constant_speed(cfg, seeds=[100_000])
    with pytest.raises(ValueError, match="outside"):
        constant_policy(3.0, cfg)
