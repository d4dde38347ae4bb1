import math

import pytest

from patrolbook.config import PatrolConfig


@pytest.mark.parametrize("field, value", [
    ("fps", -10.0), ("fps", 0.0), ("fps", math.nan), ("w_fov", 0.0), ("aisle_length", -1.0),
    ("frame_size", 0), ("horizon", 0), ("e_d", 0.0), ("v_min", -0.1), ("person_radius", 0.0),
    ("physics_substeps", 0), ("fps", math.inf), ("n_zones", -1),
])
def test_invalid_value_names_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        PatrolConfig(**{field: value})


def test_v_min_must_be_below_v_max():
    with pytest.raises(ValueError, match="v_min"):
        PatrolConfig(v_min=2.0, v_max=2.0)


def test_zones_must_fit_the_aisle():
    with pytest.raises(ValueError, match="aisle_length"):
        PatrolConfig(n_zones=10)


def test_footprint_larger_than_aisle_is_refused():
    with pytest.raises(ValueError, match="w_fov"):
        PatrolConfig(w_fov=50.0)


def test_bool_is_not_a_number():
    with pytest.raises(ValueError, match="fps"):
        PatrolConfig(fps=True)


def test_frozen_and_round_trips_through_dict():
    cfg = PatrolConfig(fps=5.0)
    with pytest.raises(Exception):
        cfg.fps = 3.0
    assert PatrolConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown"):
        PatrolConfig.from_dict({**cfg.to_dict(), "colour": 1})


def test_derived_quantities():
    # numbers worked out by hand, not the properties' own formulas
    assert PatrolConfig(fps=10.0, physics_substeps=2).dt == pytest.approx(0.05)
    assert PatrolConfig(fps=8.0, physics_substeps=4).dt == pytest.approx(1 / 32)
    assert PatrolConfig(frame_size=64, w_fov=4.0).px_per_m == pytest.approx(16.0)
    assert PatrolConfig(frame_size=32, w_fov=2.0).px_per_m == pytest.approx(16.0)
    assert PatrolConfig(frame_size=48, w_fov=3.0).px_per_m == pytest.approx(16.0)
    assert PatrolConfig(frame_size=64, w_fov=2.0).px_per_m == pytest.approx(32.0)


def test_footprint_wider_than_the_strip_is_refused():
    with pytest.raises(ValueError, match="w_fov"):
        PatrolConfig(w_fov=7.0)


@pytest.mark.parametrize("field, value", [("worker_share", 1.5), ("dwell_time", (3.0, 1.0)),
                                          ("person_mass", 0.0), ("arrive_radius", -1.0)])
def test_people_parameters_are_validated(field, value):
    with pytest.raises(ValueError, match=field):
        PatrolConfig(**{field: value})
