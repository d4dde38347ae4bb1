import numpy as np
import pytest
import torch
from torch import nn

from patrolbook.config import PatrolConfig
from patrolbook.explain import (check_eval_seeds, intervention, parameter_layers_top_down,
                                record, score, speeds)
from patrolbook import gradcam as gc

CFG = PatrolConfig(horizon=40)


class TinyActor(nn.Module):
    """Actor interface (pre_tanh, forward, last_conv) at a fraction of the cost."""

    def __init__(self):
        super().__init__()
        self.conv = nn.Conv2d(3, 4, 3, stride=2, padding=1)
        self.last_conv = nn.ReLU()
        self.head = nn.Linear(4, 1)

    def pre_tanh(self, obs):
        x = torch.as_tensor(obs).float()
        x = (x[None] if x.ndim == 3 else x).permute(0, 3, 1, 2) / 255  # one frame or a batch
        return self.head(self.last_conv(self.conv(x)).mean((2, 3)))

    def forward(self, obs):
        return torch.tanh(self.pre_tanh(obs))


@pytest.fixture(scope="module")
def rec_and_actor():
    torch.manual_seed(0)
    actor = TinyActor().eval()
    return record(actor, [100_003], CFG, intervene_every=2), actor


def test_eval_seeds_are_guarded():
    assert check_eval_seeds([100_000, 100_001]) == [100_000, 100_001]
    with pytest.raises(ValueError, match="100,000"):
        check_eval_seeds([5])


def test_record_matches_the_rollout(rec_and_actor):
    rec, actor = rec_and_actor
    assert rec.frames.shape == (CFG.horizon, 64, 64, 3) and rec.masks.shape == (CFG.horizon, 64, 64)
    np.testing.assert_allclose(speeds(actor, rec.frames, CFG), rec.rollouts[0].speeds, rtol=1e-5)
    for iv in rec.interventions:
        assert iv.frame % 2 == 0 and len(iv.people) == len(iv.without) == len(iv.masks)
        np.testing.assert_array_equal(iv.masks.any(axis=0), rec.masks[iv.frame])
        for w, m in zip(iv.without, iv.masks):  # the removed person's pixels changed
            assert (w[m] != rec.frames[iv.frame][m]).any()


def test_intervention_pairs_match_a_direct_computation(rec_and_actor):
    rec, actor = rec_and_actor
    maps = gc.gradcam(actor, None, rec.frames)
    res = intervention(actor, rec, maps, CFG)
    iv = rec.interventions[0]
    v0 = speeds(actor, rec.frames[iv.frame][None], CFG)[0]
    v1 = speeds(actor, iv.without[:1], CFG)[0]
    assert res.delta_speed[0] == pytest.approx(v1 - v0, abs=1e-6)
    assert res.signed_mass[0] == pytest.approx(maps[iv.frame][iv.masks[0]].sum(), rel=1e-6)
    assert res.n_pairs == sum(len(i.people) for i in rec.interventions)


def test_score_reports_every_metric_and_the_counts(rec_and_actor):
    rec, actor = rec_and_actor
    s = score(actor, rec, CFG, sanity_frames=10, sanity_draws=3)
    assert s["frames"] == CFG.horizon
    assert s["frames_used"] + s["frames_without_people"] + s["frames_with_zero_map"] == CFG.horizon
    assert [st["randomized"] for st in s["sanity_stages"]] == ["head", "conv"]
    assert s["randomized_rank_corr"] == s["sanity_stages"][-1]["mean_rank_corr"]
    assert len(s["randomized_rank_corr_per_draw"]) == 3 == s["sanity_draws"]
    assert s["randomized_rank_corr"] == pytest.approx(np.mean(s["randomized_rank_corr_per_draw"]))
    assert len(set(s["randomized_rank_corr_per_draw"])) == 3  # the draws really differ
    # the intervention correlations are Spearman(delta, -mass) over the same pairs,
    # recomputed here from the pairs themselves
    maps = gc.gradcam(actor, None, rec.frames)
    for key, on in (("intervention_rank_corr", "speed"), ("intervention_rank_corr_pre_tanh", "pre_tanh")):
        pairs = intervention(actor, rec, maps, CFG, on=on)
        assert s[key] == pytest.approx(gc.spearman(pairs.delta_speed, -pairs.signed_mass))
    assert s["intervention_pairs"] == sum(len(iv.people) for iv in rec.interventions) > 0


def test_parameter_layers_are_listed_output_first():
    assert parameter_layers_top_down(TinyActor()) == ["head", "conv"]
