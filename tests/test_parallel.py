"""parallel.pool_map keeps order and errors; the grid search it runs gives the serial numbers."""

from __future__ import annotations

import pytest

from patrolbook import baselines, parallel
from patrolbook.config import PatrolConfig
from patrolbook.env import ENV_ID, ENV_ID_V1

TASKS = [(7, 2), (9, 4), (1, 1), (30, 7)]


@pytest.mark.parametrize("workers", [1, 2])
def test_pool_map_yields_the_results_in_order(workers):
    assert list(parallel.pool_map(divmod, TASKS, workers)) == [divmod(*a) for a in TASKS]


def test_pool_map_raises_a_tasks_error():
    with pytest.raises(ZeroDivisionError):
        list(parallel.pool_map(divmod, [(1, 1), (1, 0)], workers=2))


@pytest.mark.parametrize("env_id", [ENV_ID, ENV_ID_V1])
def test_speed_search_in_two_processes_equals_one_episode_after_another(env_id):
    cfg = PatrolConfig(horizon=40)
    seeds, grid = (90_000, 90_001), baselines.speed_grid(cfg, 0.5)
    env = baselines.make_env(cfg, env_id)   # one env for every episode, as a plain loop would
    serial = [baselines.mean_return(env, baselines.constant_policy(v, cfg), seeds) for v in grid]
    for workers in (1, 2):
        v, grid_, returns = baselines.speed_search(cfg, env_id, baselines.constant_policy, grid,
                                                   seeds, workers=workers)
        assert (grid_ == grid).all() and v == grid[serial.index(max(serial))]
        assert returns.tolist() == serial                # bit for bit, not approximately
    assert len(set(serial)) > 1                          # the speeds differ, so the order matters
