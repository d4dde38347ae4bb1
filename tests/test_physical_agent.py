"""DDPG on the physical patrol (PatrolAisle-v1): dict observations through the buffer,
the nets and the losses; the patrol recorded in the config, the checkpoint and the
run-cache key; the command line choosing its defaults and scoring against the optimum."""

from __future__ import annotations

import json
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

from patrolbook import ENV_ID, ENV_ID_V1, references, runs
from patrolbook.checkpoint import load_checkpoint, save_checkpoint
from patrolbook.config import PHYSICAL_DEFAULTS, PatrolConfig, TrainConfig
from patrolbook.ddpg import ReplayBuffer, critic_loss, make_target
from patrolbook.nets import Encoder, RailEncoder, as_batch, build_actor_critic, entropy_pool
from patrolbook.train import train

TINY = dict(c1=4, c2=4, hidden=8, batch_size=8)
SPACE = gym.spaces.Dict({"image": gym.spaces.Box(0, 255, (8, 8, 3), np.uint8),
                         "speed": gym.spaces.Box(0.25, 2.0, (1,), np.float32)})


def obs(k: int) -> dict:
    return {"image": np.full((8, 8, 3), k, np.uint8), "speed": np.array([0.25 + k], np.float32)}


# --- buffer -------------------------------------------------------------------------------
def test_buffer_stores_each_key_in_its_own_dtype_and_samples_dicts():
    buf = ReplayBuffer(SPACE, capacity=4)
    assert buf.obs["image"].dtype == np.uint8 and buf.obs["speed"].dtype == np.float32
    for k in range(6):  # wraps: slots hold k = 4, 5, 2, 3
        buf.add(obs(k), [0.1 * k], float(k), obs(k + 1), False)
    b = buf.sample(16, np.random.default_rng(0))
    assert set(b.obs) == {"image", "speed"} and b.obs["image"].shape == (16, 8, 8, 3)
    k = b.reward
    torch.testing.assert_close(b.obs["image"][:, 0, 0, 0].float(), k)
    torch.testing.assert_close(b.obs["speed"][:, 0], 0.25 + k)
    torch.testing.assert_close(b.next_obs["speed"][:, 0], 1.25 + k)
    assert set(k.tolist()) <= {2.0, 3.0, 4.0, 5.0}
    assert buf.nbytes == 2 * 4 * (8 * 8 * 3 + 4) + 4 * (4 + 4 + 4)


def test_buffer_refuses_float_images_in_a_dict():
    buf = ReplayBuffer(SPACE, capacity=2)
    bad = {"image": np.zeros((8, 8, 3), np.float32), "speed": np.zeros(1, np.float32)}
    with pytest.raises(TypeError, match="uint8"):
        buf.add(bad, [0.0], 0.0, bad, False)


# --- encoder ------------------------------------------------------------------------------
def test_rail_encoder_keeps_where_along_the_rail_and_the_speed():
    torch.manual_seed(0)
    enc = RailEncoder(c1=4, c2=4, columns=4)
    left = torch.zeros(1, 16, 16, 3, dtype=torch.uint8)
    left[:, :, :4] = 200  # a bright band at the left edge ...
    right = torch.flip(left, dims=[2])  # ... and the same band at the right edge
    v = torch.tensor([[1.5]])
    h_l, h_r = enc({"image": left, "speed": v}), enc({"image": right, "speed": v})
    assert h_l.shape == (1, enc.out_dim) == (1, 2 * 4 + 4 * 4 + 1)
    pooled = 2 * 4
    # same histogram, so the same pooled features; a different column profile
    torch.testing.assert_close(h_l[:, :pooled], h_r[:, :pooled])
    assert not torch.allclose(h_l[:, pooled:-1], h_r[:, pooled:-1])
    assert h_l[0, -1] == 1.5
    torch.testing.assert_close(h_l[:, :pooled], entropy_pool(enc.feature_maps(left)))


def test_build_actor_critic_picks_the_encoder_from_the_patrol():
    v0 = build_actor_critic(TrainConfig(**TINY))
    v1 = build_actor_critic(TrainConfig(env_id=ENV_ID_V1, **TINY))
    assert type(v0.actor.encoder) is Encoder and type(v1.actor.encoder) is RailEncoder
    assert v1.shared_encoder and v1.actor.last_conv is v1.actor.encoder.relu2
    two = build_actor_critic(TrainConfig(env_id=ENV_ID_V1, shared_encoder=False, **TINY))
    assert type(two.critic.encoder) is RailEncoder and not two.shared_encoder


def test_the_critic_bootstraps_through_the_target_nets_on_dict_observations():
    torch.manual_seed(0)
    ac = build_actor_critic(TrainConfig(env_id=ENV_ID_V1, c1=4, c2=4, hidden=8))
    targ = make_target(ac)
    with torch.no_grad():  # make the target differ from the online nets
        for p in targ.parameters():
            p.add_(0.1)
    buf = ReplayBuffer(gym.make(ENV_ID_V1).observation_space, capacity=8)
    rng = np.random.default_rng(0)
    for k in range(8):
        o = {"image": rng.integers(0, 256, (64, 64, 3), dtype=np.uint8),
             "speed": np.array([0.25 + 0.2 * k], np.float32)}
        buf.add(o, [0.1 * k - 0.4], -0.01 * k, o, False)
    b = buf.sample(8, rng)
    loss, info = critic_loss(ac.critic, targ.actor, targ.critic, b, gamma=0.9, reward_scale=100)
    with torch.no_grad():
        y = 100 * b.reward + 0.9 * targ.critic(b.next_obs, targ.actor(b.next_obs)).reshape(-1)
    torch.testing.assert_close(info["backup"].reshape(-1), y)
    assert loss.item() == pytest.approx(((info["q"].reshape(-1) - y) ** 2).mean().item(), rel=1e-6)


def test_as_batch_makes_a_batch_of_one():
    o = as_batch(obs(2))
    assert o["image"].shape == (1, 8, 8, 3) and o["speed"].shape == (1, 1)
    assert as_batch(np.zeros((8, 8, 3), np.uint8)).shape == (8, 8, 3)  # nets add the batch axis


# --- config, checkpoint, cache key ----------------------------------------------------------
def test_for_env_gives_each_patrol_its_defaults():
    assert TrainConfig.for_env(ENV_ID) == TrainConfig()
    v1 = TrainConfig.for_env(ENV_ID_V1, seed=2)
    assert v1.env_id == ENV_ID_V1 and v1.seed == 2
    assert all(getattr(v1, k) == v for k, v in PHYSICAL_DEFAULTS.items())
    assert PHYSICAL_DEFAULTS["gamma"] > 0
    with pytest.raises(ValueError, match="TrainConfig.env_id must be"):
        TrainConfig(env_id="CartPole-v1")


def test_a_v1_run_records_its_patrol_and_keys_its_cache_by_it(tmp_path):
    cfg = TrainConfig.for_env(ENV_ID_V1, total_steps=40, learning_starts=20, val_episodes=0,
                              **TINY)
    env_cfg = PatrolConfig(horizon=20, frame_size=32)
    res = train(cfg, env_cfg, out_dir=tmp_path, progress=False)
    assert cfg.update_every == PHYSICAL_DEFAULTS["update_every"] == 4
    assert res.timing["updates"] == 5  # steps 20..39, one update every fourth step
    ac, cfg2, _, step = load_checkpoint(tmp_path)
    assert cfg2.env_id == ENV_ID_V1 and step == 40 and type(ac.actor.encoder) is RailEncoder
    v0 = cfg.replace(env_id=ENV_ID)
    assert runs.run_key(cfg, env_cfg) != runs.run_key(v0, env_cfg)


# --- command line ----------------------------------------------------------------------------
def test_train_env_v1_selects_the_physical_defaults(tmp_path):
    out = tmp_path / "run"
    r = subprocess.run([sys.executable, "-m", "patrolbook", "train", "--env", ENV_ID_V1,
                        "--seed", "1", "--out", str(out), "--total-steps", "30",
                        "--set", "learning_starts=20", "--set", "val_episodes=0",
                        *[a for k, v in TINY.items() for a in ("--set", f"{k}={v}")],
                        "--no-progress"], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    _, cfg, _, _ = load_checkpoint(out)
    assert cfg.env_id == ENV_ID_V1 and cfg.gamma == PHYSICAL_DEFAULTS["gamma"] and cfg.seed == 1


def test_the_patrol_is_chosen_with_env_only(tmp_path):
    from patrolbook.__main__ import main
    with pytest.raises(SystemExit) as e:
        main(["train", "--seed", "0", "--out", str(tmp_path / "run"),
              "--set", f"env_id={ENV_ID_V1}"])
    assert "chosen with --env" in str(e.value.code)
    assert not (tmp_path / "run").exists()


def test_evaluate_scores_a_v1_run_against_the_optimum_and_greedy(tmp_path, capsys, monkeypatch):
    from patrolbook.__main__ import main
    cfg = TrainConfig.for_env(ENV_ID_V1, total_steps=40, learning_starts=20, **TINY)
    env_cfg = PatrolConfig(horizon=20, frame_size=32)
    torch.manual_seed(0)
    ac = build_actor_critic(cfg)
    save_checkpoint(tmp_path / "checkpoint.pt", ac, cfg, env_cfg, step=40)
    from patrolbook.baselines import actor_policy, make_env, rollout
    env = make_env(env_cfg, ENV_ID_V1)
    by_hand = [rollout(env, actor_policy(ac.actor.eval()), s).ret for s in (100_000, 100_001)]
    seen = {}

    def fake(cfg_, seeds, cache):  # the references are the planner's: tested in test_planner
        seen.update(cfg=cfg_, seeds=list(seeds), cache=cache)
        mean = dict(optimum=-0.5, causal=-1.0, greedy=-2.0, const=-4.5, random=-9.0)
        return {"mean": mean, "const_speed": 0.5,
                "normalized": {k: (m + 4.5) / 4.0 for k, m in mean.items()}}
    monkeypatch.setattr(references, "physical_references", fake)
    assert main(["evaluate", str(tmp_path), "--episodes", "2"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert seen["cfg"] == env_cfg and seen["seeds"] == [100_000, 100_001]
    assert seen["cache"] == tmp_path / "references_v1.json"
    assert out["env_id"] == ENV_ID_V1 and out["greedy_score"] == pytest.approx(0.625)
    assert out["agent_returns"] == pytest.approx(by_hand, abs=1e-12)   # on the run's patrol, those seeds
    assert out["agent"] == pytest.approx(np.mean(out["agent_returns"]))
    assert out["normalized_score"] == pytest.approx((out["agent"] + 4.5) / 4.0)
    want = dict(optimum=-0.5, causal=-1.0, greedy=-2.0, best_constant=-4.5, random=-9.0,
                best_constant_speed=0.5, causal_score=0.875, episodes=2, seeds=[100_000, 100_001])
    assert {k: out[k] for k in want} == want   # every reference reported as the references give it


def _v1_actor(seed=0, **changes):
    torch.manual_seed(seed)
    return build_actor_critic(TrainConfig.for_env(ENV_ID_V1, **TINY, **changes)).actor.eval()


def test_gradcam_of_a_v1_actor_explains_the_command_at_the_observed_speed():
    from patrolbook import gradcam
    actor = _v1_actor()
    rng = np.random.default_rng(0)
    obs = {"image": rng.integers(0, 256, (5, 16, 16, 3), dtype=np.uint8),
           "speed": rng.uniform(0.25, 2.0, (5, 1)).astype(np.float32)}
    whole = gradcam.gradcam_full(actor, None, obs)
    chunked = gradcam.gradcam(actor, None, obs, batch_size=2)  # rows chunked key by key
    np.testing.assert_allclose(chunked, whole.maps, atol=1e-6)
    for b in range(5):  # by hand: the image alone, its speed held fixed in the target
        speed = torch.as_tensor(obs["speed"][b:b + 1])
        one = gradcam.gradcam(actor, None, obs["image"][b:b + 1],
                              lambda x: actor.pre_tanh({"image": x, "speed": speed}))
        np.testing.assert_allclose(one[0], whole.maps[b], atol=1e-6)
    # the speed enters the map: through the trunk's LayerNorm here; without a trunk (the v1
    # default) only through the heads' ReLU pattern, which a small untrained net may not change
    trunked = _v1_actor(layer_norm=True)
    assert not np.allclose(gradcam.gradcam(trunked, None, obs)[0], gradcam.gradcam(
        trunked, None, {**obs, "speed": obs["speed"] + 1.0})[0])
    with pytest.raises(ValueError, match="one row per frame"):
        gradcam.gradcam(actor, None, {**obs, "speed": obs["speed"][:3]})


def test_record_on_v1_keeps_the_observed_speed_and_the_interventions_keep_it_too():
    from patrolbook import explain, gradcam
    from patrolbook.env import accelerate
    env_cfg = PatrolConfig(horizon=12, frame_size=32)
    actor = _v1_actor(1)
    rec = explain.record(actor, [100_002], env_cfg, intervene_every=3, env_id=ENV_ID_V1)
    ro = rec.rollouts[0]
    assert rec.speed.dtype == np.float32 and rec.speed[0] == env_cfg.v_min
    np.testing.assert_allclose(rec.speed[1:], ro.speeds[:-1], atol=1e-6)  # v observed = v' before
    v_cmd = explain.speeds(actor, rec.inputs(), env_cfg)
    np.testing.assert_allclose([accelerate(float(v), float(c), env_cfg) for v, c in zip(rec.speed, v_cmd)],
                               ro.speeds, atol=1e-5)
    inp = rec.inputs([0, 3])
    assert set(inp) == {"image", "speed"} and inp["speed"].shape == (2, 1)
    assert rec.interventions, "no person in view: pick another seed for this test"
    maps = gradcam.gradcam(actor, None, rec.inputs())
    res = explain.intervention(actor, rec, maps, env_cfg)
    iv = rec.interventions[0]
    speed = rec.speed[[iv.frame]].reshape(1, 1)
    v_with = explain.speeds(actor, {"image": rec.frames[[iv.frame]], "speed": speed}, env_cfg)[0]
    v_without = explain.speeds(actor, {"image": iv.without[:1], "speed": speed}, env_cfg)[0]
    assert res.delta[0] == pytest.approx(v_without - v_with, abs=1e-6)
    assert res.n_pairs == sum(len(i.people) for i in rec.interventions)


def test_explain_scores_a_v1_run(tmp_path, capsys):
    from patrolbook.__main__ import main
    # with the trunk: without it, this small untrained actor's energy ratio on this patrol
    # comes out undefined (NaN), and this test is about the `explain` command, not that actor
    cfg = TrainConfig.for_env(ENV_ID_V1, layer_norm=True, **TINY)
    env_cfg = PatrolConfig(horizon=16, frame_size=32)
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "checkpoint.pt", build_actor_critic(cfg), cfg, env_cfg,
                    step=cfg.total_steps)
    with pytest.raises(SystemExit, match="none of the 16 recorded frames shows a person"):
        main(["explain", str(tmp_path), "--episodes", "1", "--seed", "100000"])
    assert main(["explain", str(tmp_path), "--episodes", "1", "--seed", "100002"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["env_id"] == ENV_ID_V1 and out["frames"] == 16
    assert out["frames_used"] + out["frames_without_people"] + out["frames_with_zero_map"] == 16
    assert np.isfinite(out["people_energy_ratio"]) and out["sanity_draws"] == 5
