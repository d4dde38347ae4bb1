"""The hindsight-optimal planner and the references on the physical patrol (v1)."""

import json
import math

import cv2
import gymnasium as gym
import numpy as np
import pytest

import patrolbook
from patrolbook import planner, references
from patrolbook.baselines import constant_policy, greedy_policy, make_env, rollout
from patrolbook.references import causal_policy
from patrolbook.config import PatrolConfig
from patrolbook.env import ENV_ID_V1, speed_to_action
from patrolbook.reward import entropy, reward

CFG = PatrolConfig()
SHORT = CFG.replace(horizon=150)  # long enough to meet a crowd: a plan has to brake
SEED = 100_003


@pytest.fixture(scope="module")
def field():
    return planner.entropy_field(SHORT, SEED)


@pytest.fixture(scope="module")
def plan(field):
    return planner.optimal_plan(SHORT, SEED, E=field)


def test_window_entropies_equal_entropy_of_each_window():
    rng = np.random.default_rng(0)
    g = rng.integers(0, 256, (8, 40)).astype(np.uint8)
    g[:, 10:20] = 7  # long runs of one level, as on the floor
    rgb = np.repeat(g[:, :, None], 3, axis=2)  # grey RGB: gray() returns g itself
    got = planner.window_entropies(g, 8)
    want = [entropy(np.ascontiguousarray(rgb[:, c:c + 8])) for c in range(40 - 8 + 1)]
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)


def test_frame_entropies_equal_the_camera_at_every_position():
    """Every footprint position, on frames with people crossing the footprint's edges."""
    env = gym.make(ENV_ID_V1)
    env.reset(seed=SEED)
    world, camera = env.unwrapped.world, env.unwrapped.camera
    crossings = 0
    for t in range(121):
        if t % 60 == 0:
            E = planner.frame_entropies(camera, world)
            c0, _ = planner._crossed_edges(camera, world, len(E))
            crossings += len(c0)
            for c in range(len(E)):
                world.robot.position = (CFG.w_fov / 2 + c / CFG.px_per_m, world.rail_y)
                assert camera.origin(world)[0] == c
                assert E[c] == pytest.approx(entropy(camera.frame(world)), abs=1e-12)
        world.step(0.0)
    assert crossings > 100  # the edge-band redraw was exercised


def test_field_equals_the_env_entropy_at_the_robots_positions(field):
    env = gym.make(ENV_ID_V1, config=SHORT)
    obs, info = env.reset(seed=SEED)
    rng = np.random.default_rng(0)
    for t in range(SHORT.horizon):
        c0, _ = env.unwrapped.camera.origin(env.unwrapped.world)
        assert field[t, c0] == pytest.approx(info["entropy"], abs=1e-12)
        obs, _, _, _, info = env.step(rng.uniform(-1, 1, 1).astype(np.float32))


def test_plan_replayed_in_the_env_earns_what_the_planner_reports(plan):
    env = gym.make(ENV_ID_V1, config=SHORT)
    _, info = env.reset(seed=SEED)
    rewards = []
    for t, a in enumerate(plan.actions(SHORT)):
        assert info["position"] == plan.positions[t]
        _, r, _, _, info = env.step(a)
        assert info["speed"] == plan.speeds[t]
        rewards.append(r)
    np.testing.assert_allclose(rewards, plan.rewards, rtol=0, atol=1e-12)
    assert sum(rewards) == pytest.approx(plan.ret, abs=1e-9)


TURNS = CFG.replace(aisle_length=12.0, n_zones=1, horizon=250, n_wanderers=0, people_per_zone=(2, 3))
"""A short aisle with few people: the robot turns back at both ends within the episode."""


def test_plan_replays_in_the_env_through_turn_backs():
    """The plan's positions, directions and rewards follow the env's through each turn."""
    cfg = TURNS
    plan = planner.optimal_plan(cfg, SEED)
    env = gym.make(ENV_ID_V1, config=cfg)
    ro = rollout(env, lambda obs, info, a=iter(plan.actions(cfg)): next(a), SEED)
    assert np.count_nonzero(np.diff(ro.directions)) >= 2   # turned back at both ends
    np.testing.assert_array_equal(ro.speeds, plan.speeds)
    np.testing.assert_allclose(ro.rewards, plan.rewards, rtol=0, atol=1e-12)


def test_plan_takes_the_best_candidate_at_its_unfolded_position():
    """At every step the plan's speed maximises r + V_{t+1} among the levels in reach and the
    frame's v*, with V_{t+1} read at the distance driven so far (mod one round trip), which
    this test counts from the speeds, not from the position and direction as forward does."""
    cfg = TURNS
    E = planner.entropy_field(cfg, SEED)
    grid = planner.Grid.make(cfg)
    V = planner.backward(E, cfg, grid)
    plan = planner.forward(E, V, cfg, grid, SEED)
    s = np.r_[0.0, np.cumsum(plan.speeds[:-1] / cfg.fps)] % grid.round_trip
    v_prev = np.r_[cfg.v_min, plan.speeds[:-1]]
    step = cfg.a_max / cfg.fps
    e = E[np.arange(cfg.horizon), planner.footprint_column(plan.positions, cfg, E.shape[1])]

    def q(t, v):
        return reward(e[t], v, cfg.e_d, cfg.fps, cfg.w_fov) + planner.interpolate(
            V[t + 1], s[t] + v / cfg.fps, v, grid)
    for t in range(cfg.horizon):
        v_star = np.clip(cfg.e_d * cfg.fps * cfg.w_fov / e[t], cfg.v_min, cfg.v_max)
        cand = np.append(grid.speeds[np.abs(grid.speeds - v_prev[t]) <= step * (1 + 1e-9)],
                         np.clip(v_star, v_prev[t] - step, v_prev[t] + step))
        assert q(t, plan.speeds[t]) >= q(t, cand).max() - 1e-6, t
    assert (np.diff(planner.fold(s, cfg)) < 0).any()   # the path turns back: s is tested there too


def test_plan_respects_the_acceleration_limit(plan):
    step = SHORT.a_max / SHORT.fps
    dv = np.diff(np.concatenate([[SHORT.v_min], plan.speeds]))
    assert np.all(np.abs(dv) <= step + 1e-12)
    assert np.all((plan.speeds >= SHORT.v_min) & (plan.speeds <= SHORT.v_max))
    assert dv.min() < -step / 2  # it brakes somewhere: the limit is in play


def test_optimum_beats_greedy_causal_and_constant_on_the_same_episode(plan):
    env = make_env(SHORT, ENV_ID_V1)
    for policy in (greedy_policy(SHORT), causal_policy(SHORT), constant_policy(0.5, SHORT)):
        assert rollout(env, policy, SEED).ret <= plan.ret + 1e-9
    assert rollout(env, greedy_policy(SHORT), SEED).ret < plan.ret - 0.01


def test_uniform_floor_optimum_is_the_full_acceleration_ramp():
    """On a floor of one entropy everywhere the best plan accelerates at a_max until it
    reaches the oracle speed, then holds it: the return is known in closed form."""
    cfg = CFG.replace(horizon=60)
    e_f = cfg.e_d * cfg.fps * cfg.w_fov / 1.0  # oracle speed 1.0 m/s
    E = np.full((cfg.horizon, 577), e_f)
    plan = planner.optimal_plan(cfg, 0, E=E)
    v = np.minimum(cfg.v_min + cfg.a_max / cfg.fps * np.arange(1, cfg.horizon + 1), 1.0)
    want = reward(e_f, v, cfg.e_d, cfg.fps, cfg.w_fov).sum()
    assert plan.ret == pytest.approx(want, abs=1e-9)
    np.testing.assert_allclose(plan.speeds, v, atol=1e-9)


def test_grid_respects_the_limit_and_validates():
    for m in (1, 2, 3):
        grid = planner.Grid.make(CFG, planner.DS, m)
        dv = np.diff(grid.speeds)
        assert grid.speeds[0] == CFG.v_min and grid.speeds[-1] == CFG.v_max
        assert grid.reach >= m and grid.reach * dv.max() <= CFG.a_max / CFG.fps + 1e-12
        assert grid.n_cells * grid.ds == pytest.approx(2 * (CFG.aisle_length - CFG.w_fov))
        # the range divides into whole steps at the defaults: exactly m levels per a_max/fps
        np.testing.assert_allclose(dv, CFG.a_max / CFG.fps / m, rtol=1e-12)
        assert grid.ds == planner.DS   # one round trip divides into whole cells
    assert planner.Grid.make(CFG, 0.3).ds == pytest.approx(0.3, rel=0.01)   # else the nearest that does
    with pytest.raises(ValueError, match="ds"):
        planner.Grid.make(CFG, 0.0)
    with pytest.raises(ValueError, match="levels_per_step"):
        planner.Grid.make(CFG, planner.DS, 0)


def _n_windows(cfg):
    """Footprint positions along the aisle, one pixel column apart (E's second axis)."""
    return int(round((cfg.aisle_length - cfg.w_fov) * cfg.px_per_m)) + 1


def _scalar_backup(e_of_cell, V_next, cfg, grid):
    """One backup of the planner's equation, state by state in plain Python: the levels in
    reach and the frame's v* (if in reach) as candidates, V_next linear in s and in v."""
    J, K = V_next.shape
    v, dv, step = grid.speeds, grid.speeds[1] - grid.speeds[0], cfg.a_max / cfg.fps

    def V_at(s, u):
        pos = s / grid.ds
        j0 = math.floor(pos)
        a = pos - j0
        lev = min(max((u - v[0]) / dv, 0.0), K - 1.0)
        k0 = min(math.floor(lev), K - 2)
        b = lev - k0
        row = lambda j: (1 - b) * V_next[j % J, k0] + b * V_next[j % J, k0 + 1]
        return (1 - a) * row(j0) + a * row(j0 + 1)

    V = np.empty((J, K))
    for j in range(J):
        e, s = float(e_of_cell[j]), j * grid.ds
        v_star = min(max(cfg.e_d * cfg.fps * cfg.w_fov / e, cfg.v_min), cfg.v_max)
        for k in range(K):
            cands = [float(v[kk]) for kk in range(max(0, k - grid.reach), min(K, k + grid.reach + 1))]
            if abs(v_star - v[k]) <= step * (1 + 1e-9):
                cands.append(v_star)
            V[j, k] = max(-abs(cfg.e_d - e * u / (cfg.fps * cfg.w_fov)) + V_at(s + u / cfg.fps, u)
                          for u in cands)
    return V


def test_backward_equals_a_state_by_state_backup():
    """planner.backward, vectorised, against the same equation solved one state at a time,
    on a short aisle and a random field (three steps from V_T = 0)."""
    cfg = CFG.replace(aisle_length=12.0, n_zones=1, horizon=3)
    grid = planner.Grid.make(cfg)
    n_windows = _n_windows(cfg)
    E = np.random.default_rng(0).uniform(0.2, 3.0, (cfg.horizon, n_windows))
    cols = planner.footprint_column(planner.fold(np.arange(grid.n_cells) * grid.ds, cfg), cfg, n_windows)
    V = planner.backward(E, cfg, grid)
    assert V.shape == (cfg.horizon + 1, grid.n_cells, len(grid.speeds)) and V.dtype == np.float32
    want = np.zeros((grid.n_cells, len(grid.speeds)))
    assert np.all(V[cfg.horizon] == 0)
    for t in range(cfg.horizon - 1, -1, -1):
        want = _scalar_backup(E[t, cols], want, cfg, grid)
        np.testing.assert_allclose(V[t], want, rtol=0, atol=1e-5)   # V is stored as float32
    assert np.ptp(V[0]) > 0.01   # the field varies: a wrong index would show


def test_footprint_column_at_the_ends_is_the_cameras():
    env = gym.make(ENV_ID_V1)
    env.reset(seed=SEED)
    world, camera = env.unwrapped.world, env.unwrapped.camera
    n = _n_windows(CFG)
    x_min, x_max = CFG.w_fov / 2, CFG.aisle_length - CFG.w_fov / 2
    for x in (x_min, x_min + 1.0, x_max - 1.0, x_max):
        world.robot.position = (x, world.rail_y)
        assert planner.footprint_column(x, CFG, n) == camera.origin(world)[0]
    np.testing.assert_array_equal(planner.footprint_column([x_min - 1, x_min, x_max, x_max + 1], CFG, n),
                                  [0, 0, n - 1, n - 1])


def test_field_follows_the_config_it_is_given():
    """A config with other people gives another floor, and the field follows it."""
    cfg = CFG.replace(horizon=40, n_wanderers=4, people_per_zone=(2, 3))
    E = planner.entropy_field(cfg, SEED)
    env = gym.make(ENV_ID_V1, config=cfg)
    _, info = env.reset(seed=SEED)
    for t in range(cfg.horizon):
        c0, _ = env.unwrapped.camera.origin(env.unwrapped.world)
        assert E[t, c0] == pytest.approx(info["entropy"], abs=1e-12)
        _, _, _, _, info = env.step(np.array([1.0], np.float32))


def test_fold_reflects_at_the_ends():
    x_min, x_max = CFG.w_fov / 2, CFG.aisle_length - CFG.w_fov / 2
    trip = 2 * (x_max - x_min)
    np.testing.assert_allclose(planner.fold(np.array([0.0, 1.0, trip / 2, trip / 2 + 1, trip]), CFG),
                               [x_min, x_min + 1, x_max, x_max - 1, x_min])


def test_references_cached_per_seed(tmp_path, monkeypatch):
    cfg = CFG.replace(horizon=40)
    cache = tmp_path / "refs.json"
    first = references.physical_references(cfg, [SEED], cache)
    assert set(first["returns"]) == set(references.POLICIES)
    assert first["normalized"]["optimum"] == 1.0 and first["normalized"]["const"] == 0.0
    assert first["returns"]["greedy"][0] <= first["returns"]["optimum"][0] + 1e-9
    entries = json.loads(cache.read_text())
    assert {e["seed"] for e in entries} == {"const", "cap", SEED}

    def fail(*args, **kwargs):
        raise AssertionError("recomputed a cached reference")
    for name in ("optimal_plan", "best_constant_speed", "speed_search", "tune_cap"):  # every way to compute one
        monkeypatch.setattr(references, name, fail)
    monkeypatch.setattr(references.parallel, "pool_map", fail)
    again = references.physical_references(cfg, [SEED], cache)
    caps, cap_returns = again.pop("cap_curve")
    np.testing.assert_array_equal(caps, first.pop("cap_curve")[0])
    assert again == first and caps[int(np.argmax(cap_returns))] == again["v_cap"]
    with pytest.raises(AssertionError, match="recomputed"):  # another config is another key
        references.physical_references(cfg.replace(a_max=1.0), [SEED], cache)
    with pytest.raises(ValueError, match="seeds"):
        references.physical_references(cfg, [-1], cache)
    with pytest.raises(ValueError, match="at least one seed"):
        references.physical_references(cfg, [], cache)


def test_reference_cache_key_changes_with_each_thing_the_references_depend_on(monkeypatch):
    base = references.cache_key(CFG)
    assert json.loads(json.dumps(base)) == base   # compared with keys read back from JSON
    changed = [references.cache_key(CFG.replace(a_max=1.0))]
    for name, value in (("DS", planner.DS / 2), ("LEVELS_PER_STEP", 3), ("CAUSAL_BAND", 8),
                        ("TUNING_SEEDS", (90_000,))):
        with monkeypatch.context() as m:
            m.setattr(references, name, value)
            changed.append(references.cache_key(CFG))
    with monkeypatch.context() as m:
        m.setattr(references, "source_digest", lambda modules: "other code")
        changed.append(references.cache_key(CFG))
    assert all(key != base for key in changed)


def test_causal_policy_keeps_under_its_cap_and_validates_it():
    env = make_env(CFG, ENV_ID_V1)
    free = rollout(env, causal_policy(CFG), SEED)
    capped = rollout(env, causal_policy(CFG, v_cap=1.0), SEED)
    assert free.speeds.max() > 1.5  # uncapped, it drives fast on the empty floor
    assert capped.speeds.max() <= 1.0 + 1e-12
    for bad in (0.1, 2.5):
        with pytest.raises(ValueError, match="v_cap"):
            causal_policy(SHORT, v_cap=bad)


def _causal_by_hand(image, cfg, band):
    """(command travelling left, travelling right), m/s: the floor beyond each edge repeats that
    edge's `band` columns; from every frame d = 0 .. w_fov ahead, the fastest speed that can
    still brake to its v* in time. Entropies from np.unique counts, independent of cv2."""
    g = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    n = g.shape[1]
    ext = np.concatenate([np.tile(g[:, :band], (1, n // band)), g, np.tile(g[:, -band:], (1, n // band))], axis=1)

    def v_star(k):   # oracle speed of the frame k columns on (k < 0: to the left)
        _, counts = np.unique(ext[:, n + k:2 * n + k], return_counts=True)
        p_ = counts / counts.sum()
        e = float(-(p_ * np.log2(p_)).sum())
        return min(max(cfg.e_d * cfg.fps * cfg.w_fov / e, cfg.v_min), cfg.v_max)
    d = lambda k: k / cfg.px_per_m
    return tuple(min(math.sqrt(v_star(sign * k) ** 2 + 2 * cfg.a_max * d(k)) for k in range(n + 1))
                 for sign in (-1, 1))


def test_causal_policy_commands_what_its_priors_give_by_hand():
    cfg = CFG.replace(a_max=0.05)   # slow braking: the floor ahead, not only this frame, sets the command
    env = make_env(cfg, ENV_ID_V1)
    obs, info = env.reset(seed=SEED)
    empty = env.unwrapped.camera.frame(env.unwrapped.world, exclude=range(len(env.unwrapped.world.people)))
    rng = np.random.default_rng(0)
    n, band = cfg.frame_size, 16
    palette = rng.integers(0, 256, (6, 3), dtype=np.uint8)       # a crowd of six colours
    commands = []
    for cols in (slice(n - 8, n), slice(0, 8), slice(24, 40)):     # at the right edge, the left, the middle
        image = empty.copy()
        image[:, cols] = palette[rng.integers(0, 6, image[:, cols].shape[:2])]
        left, right = _causal_by_hand(image, cfg, band)
        commands.append((left, right))
        act = lambda policy, direction: float(policy({"image": image}, {"direction": direction})[0])
        both = causal_policy(cfg, band=band)
        assert act(both, 1.0) == act(both, -1.0) == pytest.approx(float(speed_to_action(min(left, right), cfg)), abs=1e-9)
        directed = causal_policy(cfg, band=band, knows_direction=True)
        assert act(directed, 1.0) == pytest.approx(float(speed_to_action(right, cfg)), abs=1e-9)
        assert act(directed, -1.0) == pytest.approx(float(speed_to_action(left, cfg)), abs=1e-9)
        capped = causal_policy(cfg, v_cap=0.5, band=band)
        assert act(capped, 1.0) == pytest.approx(float(speed_to_action(min(left, right, 0.5), cfg)), abs=1e-9)
    (l_r, r_r), (l_l, r_l), _ = commands
    dense = rng.integers(0, 256, empty.shape, dtype=np.uint8)      # v* below v_min everywhere
    for image, want in ((empty, 1.0), (dense, -1.0)):                 # actions stay in [-1, 1]
        assert float(causal_policy(cfg)({"image": image}, {})[0]) == pytest.approx(want, abs=1e-12)
    assert cfg.v_min < r_r < l_r and cfg.v_min < l_l < r_l   # the crowd continues beyond its edge
    for ok in (1, n):
        causal_policy(cfg, band=ok)
    for bad in (0, n + 1):
        with pytest.raises(ValueError, match="band"):
            causal_policy(cfg, band=bad)


def test_tune_cap_picks_the_best_cap_on_the_tuning_seeds():
    cfg = CFG.replace(horizon=60)
    seeds = (90_000, 90_001)
    best, grid, returns = references.tune_cap(cfg, seeds, step=0.5)
    env = make_env(cfg, ENV_ID_V1)
    by_hand = [np.mean([rollout(env, causal_policy(cfg, v), s).ret for s in seeds]) for v in grid]
    np.testing.assert_allclose(returns, by_hand, rtol=0, atol=1e-12)
    assert best == grid[int(np.argmax(by_hand))] and len(set(np.round(by_hand, 9))) > 1
    with pytest.raises(ValueError, match="tuning seeds"):
        references.tune_cap(cfg, (100_000,))


def test_env_ids():
    assert patrolbook.ENV_ID_V1 == "patrolbook/PatrolAisle-v1" == ENV_ID_V1
