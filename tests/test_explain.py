import numpy as np
import pytest
import torch
from torch import nn

from patrolbook.config import PatrolConfig
from patrolbook.explain import (Intervention, Record, check_eval_seeds, intervention,
                                parameter_layers_top_down, record, score, speeds)
from patrolbook import gradcam
from toy_actors import BrightnessActor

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
    maps = gradcam.gradcam(actor, None, rec.frames)
    res = intervention(actor, rec, maps, CFG)
    iv = rec.interventions[0]
    v0 = speeds(actor, rec.frames[iv.frame][None], CFG)[0]
    v1 = speeds(actor, iv.without[:1], CFG)[0]
    assert res.delta[0] == pytest.approx(v1 - v0, abs=1e-6)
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
    maps = gradcam.gradcam(actor, None, rec.frames)
    for key, on in (("intervention_rank_corr", "speed"), ("intervention_rank_corr_pre_tanh", "pre_tanh")):
        pairs = intervention(actor, rec, maps, CFG, on=on)
        assert s[key] == pytest.approx(gradcam.spearman(pairs.delta, -pairs.signed_mass))
    assert s["intervention_pairs"] == sum(len(iv.people) for iv in rec.interventions) > 0


def test_parameter_layers_are_listed_output_first():
    assert parameter_layers_top_down(TinyActor()) == ["head", "conv"]


def scene(people, exclude=()):
    """people: (slice_y, slice_x, value) each; the 8x8 frame without those in `exclude`."""
    f = np.zeros((8, 8, 3), np.uint8)
    for i, (sy, sx, v) in enumerate(people):
        if i not in exclude:
            f[sy, sx] = v
    return f


def test_intervention_ranks_people_by_their_known_effect():
    # brightness sums 200, 800, 300 in the first frame, 360, 250 in the second
    scenes = [[(slice(0, 1), slice(0, 1), 200), (slice(2, 4), slice(2, 4), 200),
               (slice(6, 7), slice(0, 3), 100)],
              [(slice(0, 2), slice(5, 7), 90), (slice(5, 6), slice(5, 6), 250)]]
    frames = np.stack([scene(p) for p in scenes])
    ivs = []
    for t, people in enumerate(scenes):
        without = np.stack([scene(people, exclude=(i,)) for i in range(len(people))])
        ivs.append(Intervention(t, np.arange(len(people)), without,
                                np.any(without != frames[t], axis=-1)))
    rec = Record(frames, frames.any(axis=-1), np.zeros(2, int), interventions=ivs)
    actor = BrightnessActor()
    maps = gradcam.gradcam(actor, None, frames)
    for on in ("speed", "pre_tanh"):
        r = intervention(actor, rec, maps, CFG, on=on)
        assert r.n_pairs == 5 and r.rho == pytest.approx(1.0)
        assert (r.delta > 0).all() and (r.signed_mass < 0).all()
    # removing a person raises u by exactly their brightness sum / (64 pixels x 255)
    u = intervention(actor, rec, maps, CFG, on="pre_tanh")
    np.testing.assert_allclose(u.delta, np.array([200, 800, 300, 360, 250]) / 64 / 255,
                               rtol=1e-5)
    # an anti-faithful map (the signs flipped) scores -1
    assert intervention(actor, rec, -maps, CFG).rho == pytest.approx(-1.0)
