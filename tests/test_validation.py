"""Property tests of the input validators (actions, PatrolConfig, TrainConfig) and of the
world's invariants: hypothesis draws values of every kind, and each is either accepted as
the right value or refused with an error naming what was wrong."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hypothesis.extra import numpy as hnp

import patrolbook
from patrolbook.config import PatrolConfig
from patrolbook.env import validate_action
from patrolbook.train import TrainConfig
from patrolbook.world import World

PROPERTY = settings(derandomize=True, max_examples=200, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow])


def is_integer(x) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def is_real(x) -> bool:
    return (isinstance(x, (int, float, np.integer, np.floating))
            and not isinstance(x, (bool, np.bool_)))


# --- actions --------------------------------------------------------------------------------
scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                    st.floats(allow_nan=True, allow_infinity=True),
                    st.floats(width=32).map(np.float32), st.complex_numbers(max_magnitude=5),
                    st.text(max_size=3), st.just(np.True_))
arrays = hnp.arrays(st.sampled_from([np.float32, np.float64, np.int64, np.uint8, np.bool_,
                                     np.complex128, np.dtype("U3")]),
                    st.sampled_from([(), (1,), (2,), (1, 1), (0,)]))
actions = st.one_of(scalars, st.lists(scalars, max_size=3), arrays)


def real_value(action):
    """The one real number `action` stands for, or None if it is not an action."""
    if isinstance(action, np.ndarray):
        ok = action.dtype.kind in "iuf" and action.shape in ((), (1,))
        return float(action.reshape(-1)[0]) if ok else None
    if isinstance(action, list):
        return float(action[0]) if len(action) == 1 and is_real(action[0]) else None
    return float(action) if is_real(action) else None


@PROPERTY
@given(action=actions)
def test_an_action_is_one_real_number_or_refused(action):
    x = real_value(action)
    if x is not None and np.isfinite(x):
        assert validate_action(action) == min(max(x, -1.0), 1.0)
        return
    with pytest.raises(ValueError, match="action") as e:
        validate_action(action)
    if isinstance(action, np.ndarray):
        wrong_type = action.dtype.kind not in "iuf"
    elif isinstance(action, list):
        wrong_type = len(action) == 1 and not is_real(action[0])
    else:
        wrong_type = not is_real(action)
    if wrong_type:  # a TypeError too, naming what was given
        assert isinstance(e.value, TypeError) and repr(action)[:20] in str(e.value), e.value


def test_env_step_refuses_what_is_not_an_action():
    env = gym.make(patrolbook.ENV_ID, config=PatrolConfig(frame_size=16)).unwrapped
    env.reset(seed=0)
    for bad in (None, "0.5", True, 0.5 + 0j, [np.True_]):
        with pytest.raises(TypeError, match="action must be a real number"):
            env.step(bad)
    env.step(np.float32(0.5))  # numpy reals are actions


# --- configs --------------------------------------------------------------------------------
values = st.one_of(st.none(), st.booleans(), st.integers(-5, 120),
                   st.floats(-5, 120), st.just(float("nan")), st.text(max_size=2),
                   st.complex_numbers(max_magnitude=5),
                   st.lists(st.one_of(st.integers(0, 12), st.floats(0, 10), st.booleans()),
                            max_size=3),
                   st.tuples(st.integers(0, 12), st.integers(0, 12)),
                   st.sampled_from(["online", "target", "ou", "gaussian"]),
                   st.integers(0, 50).map(np.int64), st.floats(0, 5).map(np.float64))

_TYPE_OK = {
    "int": is_integer, "float": is_real, "bool": lambda v: isinstance(v, bool),
    "str": lambda v: isinstance(v, str), "float | None": lambda v: v is None or is_real(v),
    "tuple[int, int]": lambda v: isinstance(v, (list, tuple)) and len(v) == 2
    and all(map(is_integer, v)),
    "tuple[float, float]": lambda v: isinstance(v, (list, tuple)) and len(v) == 2
    and all(map(is_real, v)),
}


def check_one_field(cls, name: str, value) -> None:
    kind = next(f.type for f in dataclasses.fields(cls) if f.name == name)
    if not _TYPE_OK[kind](value):
        with pytest.raises(TypeError, match=rf"{cls.__name__}\.{name}\b") as e:
            cls(**{name: value})
        assert isinstance(e.value, ValueError)  # also caught as a bad value
        return
    try:
        cfg = cls(**{name: value})
    except ValueError as e:  # the right type, out of range
        assert not isinstance(e, TypeError) and name in str(e), e
        return
    stored = getattr(cfg, name)
    if kind.startswith("tuple"):
        assert type(stored) is tuple and stored == tuple(value)
    else:
        assert stored == value and (value is None or type(stored) in (int, float, bool, str))
    if kind == "int":
        assert type(stored) is int
    assert cls.from_dict(cfg.to_dict()) == cfg


@PROPERTY
@given(name=st.sampled_from([f.name for f in dataclasses.fields(PatrolConfig)]), value=values)
def test_patrol_config_types_every_field(name, value):
    check_one_field(PatrolConfig, name, value)


@PROPERTY
@given(name=st.sampled_from([f.name for f in dataclasses.fields(TrainConfig)]), value=values)
def test_train_config_types_every_field(name, value):
    check_one_field(TrainConfig, name, value)


def test_the_probed_config_values_are_refused_where_written():
    for name, value in [("horizon", 10.5), ("n_zones", 2.5), ("physics_substeps", 1.5),
                        ("frame_size", 64.0), ("antialias", "no"), ("horizon", True)]:
        with pytest.raises(TypeError, match=f"PatrolConfig.{name}"):
            PatrolConfig(**{name: value})
    assert PatrolConfig(people_per_zone=[6, 10]).people_per_zone == (6, 10)
    assert PatrolConfig(dwell_time=np.array([1.0, 2.0])).dwell_time == (1.0, 2.0)
    with pytest.raises(TypeError, match="from_dict needs a mapping"):
        PatrolConfig.from_dict([("horizon", 5)])


def test_env_config_may_be_a_dict():
    env = gym.make(patrolbook.ENV_ID, config={"horizon": 20, "people_per_zone": [1, 2]})
    assert env.unwrapped.cfg == PatrolConfig(horizon=20, people_per_zone=(1, 2))
    with pytest.raises(ValueError, match="unknown PatrolConfig fields"):
        gym.make(patrolbook.ENV_ID, config={"colour": 1})
    with pytest.raises(TypeError, match="config must be a PatrolConfig"):
        gym.make(patrolbook.ENV_ID, config="default")


# --- the world ------------------------------------------------------------------------------
@PROPERTY
@given(seed=st.integers(0, 2**32 - 1), n_zones=st.integers(0, 3),
       crowd=st.tuples(st.integers(0, 8), st.integers(0, 4)), n_wanderers=st.integers(0, 4),
       substeps=st.integers(1, 3), speeds=st.lists(st.floats(0.25, 2.0), min_size=1, max_size=5))
def test_world_invariants(seed, n_zones, crowd, n_wanderers, substeps, speeds):
    cfg = PatrolConfig(n_zones=n_zones, people_per_zone=(crowd[0], crowd[0] + crowd[1]),
                       n_wanderers=n_wanderers, physics_substeps=substeps)
    w = World(cfg, np.random.default_rng(seed))
    lo, hi = cfg.people_per_zone
    assert n_zones * lo + n_wanderers <= w.n_people <= n_zones * hi + n_wanderers
    edges = [0.0] + [x for z in w.zones for x in (z.start, z.end)] + [cfg.aisle_length]
    assert all(b - a >= cfg.zone_gap - 1e-9 for a, b in zip(edges[::2], edges[1::2]))
    r, tol = cfg.person_radius, 0.03  # soft contacts: a pushed body sinks up to ~2 cm into a wall (2.04 cm, seed 180)
    for t in range(60):
        v = speeds[t % len(speeds)]
        x0 = w.robot_x
        w.step(v)
        p = w.people_positions()
        assert p.shape == (w.n_people, 2) and np.isfinite(p).all()
        assert np.all(p[:, 0] >= r - tol) and np.all(p[:, 0] <= cfg.aisle_length - r + tol)
        assert np.all(p[:, 1] >= r - tol) and np.all(p[:, 1] <= cfg.aisle_width - r + tol)
        assert w.robot.position.y == cfg.aisle_width / 2 and w.direction in (-1.0, 1.0)
        assert w.x_min <= w.robot_x <= w.x_max
        assert abs(w.robot_x - x0) <= v / cfg.fps + 1e-9  # never further than v / fps
    assert w.time == pytest.approx(60 / cfg.fps)
