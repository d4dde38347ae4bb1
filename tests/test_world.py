import numpy as np
from hypothesis import HealthCheck, given, settings, strategies as st

from patrolbook.config import PatrolConfig
from patrolbook.world import World, draw_zones

CFG = PatrolConfig()


def test_zones_keep_their_gaps():
    for seed in range(50):
        zones = draw_zones(CFG, np.random.default_rng(seed))
        edges = [0.0] + [x for z in zones for x in (z.start, z.end)] + [CFG.aisle_length]
        gaps = np.diff(edges)[::2]
        assert len(zones) == CFG.n_zones
        assert np.all(gaps >= CFG.zone_gap - 1e-9)
        assert all(abs(z.end - z.start - CFG.zone_length) < 1e-9 for z in zones)


def test_people_gather_in_their_zones_initially():
    w = World(CFG, np.random.default_rng(3))
    x = w.people_positions()[:, 0]
    in_zone = np.zeros(len(x), bool)
    for z in w.zones:
        in_zone |= (x >= z.start) & (x <= z.end)
    assert in_zone.sum() >= w.n_people - CFG.n_wanderers


def test_people_walk_and_collide():
    w = World(CFG, np.random.default_rng(1))
    p0 = w.people_positions().copy()
    for _ in range(100):
        w.step(1.0)
    p1 = w.people_positions()
    assert np.median(np.linalg.norm(p1 - p0, axis=1)) > 0.3  # they moved
    d = np.linalg.norm(p1[:, None] - p1[None], axis=2) + np.eye(len(p1)) * 9
    assert d.min() > 2 * CFG.person_radius * 0.8  # bodies push each other apart


@settings(max_examples=12, deadline=None, derandomize=True,  # same examples every run
          suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**31 - 1), speeds=st.lists(st.floats(0.25, 2.0), min_size=1, max_size=8))
def test_people_stay_in_the_aisle_and_robot_on_the_rail(seed, speeds):
    w = World(CFG, np.random.default_rng(seed))
    r, tol = CFG.person_radius, 0.03  # soft contacts: a pushed body sinks up to ~2 cm into a wall (2.04 cm, seed 180)
    for t in range(600):  # a minute of walking, the robot changing speed now and then
        w.step(speeds[t % len(speeds)])
        p = w.people_positions()
        assert np.all(p[:, 0] >= r - tol) and np.all(p[:, 0] <= CFG.aisle_length - r + tol)
        assert np.all(p[:, 1] >= r - tol) and np.all(p[:, 1] <= CFG.aisle_width - r + tol)
        assert w.robot.position.y == CFG.aisle_width / 2
        assert w.x_min <= w.robot_x <= w.x_max


def test_robot_turns_back_at_the_ends():
    w = World(CFG, np.random.default_rng(0))
    xs, dirs = [], []
    for _ in range(600):
        w.step(2.0)
        xs.append(w.robot_x); dirs.append(w.direction)
    dirs = np.array(dirs)
    assert (dirs == -1).any() and (np.diff(dirs) == 2).any()  # it reversed both ways
    assert max(xs) <= w.x_max and min(xs) >= w.x_min
    step = np.abs(np.diff(xs))
    assert np.all(step <= 0.2 + 1e-9)  # never jumps further than v / fps


def test_same_seed_same_world():
    a, b = World(CFG, np.random.default_rng(7)), World(CFG, np.random.default_rng(7))
    for _ in range(200):
        a.step(1.3); b.step(1.3)
    np.testing.assert_array_equal(a.people_positions(), b.people_positions())


def test_steering_force_relaxes_toward_the_desired_velocity():
    from patrolbook.world import steering_force
    p = np.array([[0.0, 0.0], [0.0, 0.0]])
    t = np.array([[3.0, 4.0], [0.25, 0.0]])  # far (5 m) and inside slow_radius
    v = np.zeros((2, 2))
    f = steering_force(p, v, t, CFG)
    k = CFG.person_mass / CFG.steer_tau
    np.testing.assert_allclose(f[0], k * CFG.walk_speed * np.array([0.6, 0.8]))
    np.testing.assert_allclose(f[1], k * CFG.walk_speed * 0.25 / CFG.slow_radius * np.array([1, 0]))
    np.testing.assert_allclose(steering_force(p, f / k, t, CFG), 0, atol=1e-12)  # at v_des: no force


def test_people_stand_at_their_spot_before_moving_on():
    w = World(CFG, np.random.default_rng(5))
    stood = np.zeros(w.n_people)
    for _ in range(300):
        w.step(1.0)
        stood += w.standing
    assert (stood > 0).mean() > 0.8  # most people stood somewhere
    assert (stood < 300).all()       # and nobody stood for ever
