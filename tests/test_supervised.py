"""The supervised baseline: frame collection and the regression onto the oracle action."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from patrolbook.config import PatrolConfig
from patrolbook.env import speed_to_action
from patrolbook.supervised import action_mse, collect_frames, fit_oracle
from patrolbook.train import TrainConfig, build_actor_critic

TINY_ENV = PatrolConfig(horizon=60, frame_size=32)
TINY_NET = TrainConfig(c1=8, c2=8, hidden=16)


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny nets run on one thread; the caller's count is restored, so later tests do not
    depend on the order they run in."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def frameset():
    return collect_frames(TINY_ENV, seeds=[0, 1, 2], max_frames=150)


def _actor(seed: int):
    torch.manual_seed(seed)
    return build_actor_critic(TINY_NET).actor


def test_collect_frames_shapes_labels_and_cut(frameset):
    fs = frameset
    assert len(fs) == 150 and fs.seeds == (0, 1, 2)          # 60 + 60 + 30 frames
    assert fs.frames.shape == (150, 32, 32, 3) and fs.frames.dtype == np.uint8
    assert fs.oracle_actions.dtype == np.float32 and fs.oracle_actions.shape == (150,)
    np.testing.assert_allclose(fs.oracle_actions, speed_to_action(fs.oracle_speeds, TINY_ENV),
                               atol=1e-6)
    assert np.all(np.abs(fs.oracle_actions) <= 1.0)
    assert len(collect_frames(TINY_ENV, seeds=[0, 1], max_frames=50).seeds) == 1
    again = collect_frames(TINY_ENV, seeds=[0, 1, 2], max_frames=150)
    assert np.array_equal(again.frames, fs.frames)            # seeded: same frames


def test_collect_frames_refuses_held_out_seeds():
    for seeds in ([90_000], [100_000], [-1], []):
        with pytest.raises(ValueError):
            collect_frames(TINY_ENV, seeds=seeds)


def test_fit_lowers_the_loss_and_beats_the_untrained_actor(frameset):
    fs = frameset
    actor = _actor(0)
    before = action_mse(actor, fs.frames, fs.oracle_actions)
    curve = fit_oracle(actor, fs.frames, fs.oracle_actions, steps=300, batch_size=16,
                       lr=3e-3, seed=0)
    after = action_mse(actor, fs.frames, fs.oracle_actions)
    assert curve.shape == (300,) and np.all(np.isfinite(curve))
    assert curve[-30:].mean() < 0.5 * curve[:30].mean()
    assert after < 0.5 * before, (before, after)
    assert after < 0.5 * fs.oracle_actions.var()              # beats the best constant guess


def test_same_seed_identical_weights_other_seed_differs(frameset):
    fs = frameset
    nets = []
    for fit_seed in (0, 0, 1):
        actor = _actor(0)
        fit_oracle(actor, fs.frames, fs.oracle_actions, steps=30, batch_size=8, lr=1e-3,
                   seed=fit_seed)
        nets.append(actor.state_dict())
    init = _actor(0).state_dict()
    for k in init:
        assert torch.equal(nets[0][k], nets[1][k]), k
    assert any(not torch.equal(nets[0][k], init[k]) for k in init)
    assert any(not torch.equal(nets[0][k], nets[2][k]) for k in init)


def test_fit_rejects_bad_input(frameset):
    fs = frameset
    actor = _actor(0)
    with pytest.raises(ValueError, match="uint8"):
        fit_oracle(actor, fs.frames.astype(np.float32), fs.oracle_actions, 1, 4, 1e-3, 0)
    with pytest.raises(ValueError, match="oracle actions"):
        fit_oracle(actor, fs.frames, fs.oracle_actions[:-1], 1, 4, 1e-3, 0)
    with pytest.raises(ValueError, match=r"\[-1, 1\]"):
        fit_oracle(actor, fs.frames, 2 * np.ones(len(fs), np.float32), 1, 4, 1e-3, 0)
    with pytest.raises(ValueError, match="batch_size"):
        fit_oracle(actor, fs.frames, fs.oracle_actions, 1, 0, 1e-3, 0)
    with pytest.raises(ValueError, match="lr"):
        fit_oracle(actor, fs.frames, fs.oracle_actions, 1, 4, 0.0, 0)
