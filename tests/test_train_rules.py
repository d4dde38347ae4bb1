"""The training loop's rules, observed on one short run through its collaborators.

The loop (``patrolbook.train._train``) is not reimplemented here: the environments it
makes, the replay buffer it fills, the noise it draws, the exploration step and the
optimizers are wrapped so that the test sees what the loop hands them. The run is tiny
(25-frame episodes, small nets) but long enough to reach the horizon four times, to
validate three times and to move both schedules.
"""

from __future__ import annotations

import types

import gymnasium as gym
import numpy as np
import pytest
import torch

import patrolbook.train as train_mod
from patrolbook.config import PatrolConfig
from patrolbook.ddpg import GaussianNoise, OUNoise
from patrolbook.checkpoint import load_checkpoint
from patrolbook.seeds import VAL_SEED0
from patrolbook.train import TrainConfig, make_noise, train

ENV = PatrolConfig(horizon=25, frame_size=32)
CFG = TrainConfig(seed=2, total_steps=100, learning_starts=30, batch_size=8, c1=4, c2=4,
                  hidden=8, buffer_capacity=60, gamma=0.9, val_every=40, val_episodes=2,
                  update_every=3, updates_per_round=2,
                  lr_actor=2e-3, lr_critic=4e-3, lr_final_fraction=0.25,
                  noise_sigma=0.4, noise_sigma_final=0.1)
EVAL_SEED0 = 100_000
VAL_STEPS = [40, 80, 100]  # every val_every steps and at the end
# the loop's collaborators as the library defines them (wrapped afresh for every run)
REAL = dict(ReplayBuffer=train_mod.ReplayBuffer, make_noise=train_mod.make_noise,
            explore=train_mod.explore, critic_loss=train_mod.critic_loss,
            actor_loss=train_mod.actor_loss, save_checkpoint=train_mod.save_checkpoint,
            Adam=torch.optim.Adam)


class Recorder(gym.Wrapper):
    """Keeps the seed of every reset and the action and reward of every step."""

    def __init__(self, env):
        super().__init__(env)
        self.seeds, self.actions, self.rewards = [], [], []

    def reset(self, *, seed=None, options=None):
        self.seeds.append(seed)
        return self.env.reset(seed=seed, options=options)

    def step(self, action):
        self.actions.append(np.array(action, copy=True))
        out = self.env.step(action)
        self.rewards.append(out[1])
        return out


def _record_run(monkeypatch, cfg: TrainConfig, progress: bool = False, out_dir=None):
    """Train `cfg` on ENV with every collaborator of the loop wrapped; return what they saw."""
    seen = types.SimpleNamespace(envs=[], added=[], explored=[], sigmas=[], lrs=[],
                                 backups=[], buffers=[], flags=set(), losses=[], saved=[],
                                 actor_args=[], features=None)
    real_make = gym.make

    def make(*args, **kwargs):
        env = Recorder(real_make(*args, **kwargs))
        seen.envs.append(env)
        return env
    monkeypatch.setattr(train_mod, "gym", types.SimpleNamespace(make=make, Env=gym.Env))

    class Buffer(REAL["ReplayBuffer"]):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **kwargs)
            seen.buffers.append(self)

        def add(self, obs, action, reward, next_obs, terminated):
            seen.added.append((np.array(obs), np.array(action), float(reward),
                               np.array(next_obs), terminated))
            super().add(obs, action, reward, next_obs, terminated)
    monkeypatch.setattr(train_mod, "ReplayBuffer", Buffer)

    real_make_noise = REAL["make_noise"]

    def make_noise(c, rng):
        noise = real_make_noise(c, rng)
        draw = noise.__call__
        noise_type = type(noise)

        class Logged(noise_type):  # the loop sets .sigma before drawing: log it at the draw
            def __call__(self):
                seen.sigmas.append(self.sigma)
                return draw()
        noise.__class__ = Logged
        return noise
    monkeypatch.setattr(train_mod, "make_noise", make_noise)

    real_explore = REAL["explore"]

    def explore(mu, eps, *a, **k):
        out = real_explore(mu, eps, *a, **k)
        seen.explored.append((np.array(mu), np.array(eps), out.copy()))
        return out
    monkeypatch.setattr(train_mod, "explore", explore)

    real_critic_loss = REAL["critic_loss"]

    def critic_loss(critic, actor_targ, critic_targ, batch, **kwargs):
        loss, info = real_critic_loss(critic, actor_targ, critic_targ, batch, **kwargs)
        seen.features = info["features"]
        seen.flags.add((torch.are_deterministic_algorithms_enabled(), torch.get_num_threads()))
        with torch.no_grad():  # the backup of the configured gamma and scale, by hand
            q_next = critic_targ(batch.next_obs, actor_targ(batch.next_obs)).reshape(-1)
        want = (cfg.reward_scale * batch.reward
                + cfg.gamma ** cfg.n_step * (1 - batch.terminated) * q_next)
        seen.backups.append((batch, info["backup"].reshape(-1).clone(), want))
        seen.losses.append(("q", len(seen.envs[0].actions), float(loss.detach())))
        return loss, info
    monkeypatch.setattr(train_mod, "critic_loss", critic_loss)

    def actor_loss(actor, critic, obs, pre_tanh_penalty=0.0, critic_features=None):
        # the actor's update reads the critic's features of s from before the critic's step
        seen.actor_args.append((pre_tanh_penalty, critic_features is seen.features))
        loss, info = REAL["actor_loss"](actor, critic, obs, pre_tanh_penalty, critic_features)
        seen.losses.append(("pi", len(seen.envs[0].actions), float(loss.detach())))
        return loss, info
    monkeypatch.setattr(train_mod, "actor_loss", actor_loss)

    def save_checkpoint(path, ac, c, env_c, step, target=None):
        seen.saved.append(dict(step=step, ac=ac, target=target, cfg=c, env_cfg=env_c,
                               curve=path.with_name("curve.csv").read_text()))
        return REAL["save_checkpoint"](path, ac, c, env_c, step=step, target=target)
    monkeypatch.setattr(train_mod, "save_checkpoint", save_checkpoint)

    class Adam(REAL["Adam"]):
        def step(self, closure=None):
            t = len(seen.envs[0].actions) - 1  # the step after which the update runs
            seen.lrs.append((id(self), self.param_groups[0]["lr"], t))
            return super().step(closure)
    monkeypatch.setattr(train_mod.torch.optim, "Adam", Adam)

    seen.result = train(cfg, env_cfg=ENV, progress=progress, out_dir=out_dir)
    return seen




def check_training_episodes_use_seed_times_1000_plus_k(run):
    train_env = run.envs[0]
    n_episodes = CFG.total_steps // ENV.horizon          # 4 whole episodes, no reset after the last
    assert CFG.total_steps % ENV.horizon == 0
    assert train_env.seeds == [CFG.seed * 1000 + k for k in range(n_episodes)]
    assert max(train_env.seeds) < 90_000                 # below tuning, validation, evaluation
    assert len(train_env.actions) == CFG.total_steps


def check_checkpoints_are_written_at_each_validation_and_at_the_end(run):
    assert [c["step"] for c in run.saved] == VAL_STEPS + [CFG.total_steps]
    for c in run.saved:
        assert c["ac"] is run.result.ac and c["target"] is not None and c["target"] is not c["ac"]
        assert c["cfg"] == CFG and c["env_cfg"] == ENV
        rows = c["curve"].splitlines()[1:]          # the curve is written first, up to this step
        assert len(rows) == sum(1 for r in run.result.curve if r["step"] <= c["step"])
    assert load_checkpoint(run.out)[3] == CFG.total_steps
    assert run.result.checkpoint == run.out / "checkpoint.pt"
    # deploy = "target": the returned networks are the Polyak average
    target = run.saved[-1]["target"].state_dict()
    assert CFG.deploy == "target" and all(
        torch.equal(v, target[k]) for k, v in run.result.ac.state_dict().items())


def check_validation_uses_its_own_seeds_never_evaluation_ones(run):
    val_env = run.envs[1]
    n_val = len([t for t in range(1, CFG.total_steps + 1)
                 if t % CFG.val_every == 0 or t == CFG.total_steps])   # at 40, 80 and the end
    want = [VAL_SEED0 + i for i in range(CFG.val_episodes)]
    assert val_env.seeds == want * n_val
    assert all(90_005 <= s < EVAL_SEED0 for s in val_env.seeds)       # above tuning's seeds
    assert len(run.result.val_returns) == n_val
    # validation is noise-free and deterministic: each pass drives the same two patrols
    assert len(val_env.actions) == n_val * CFG.val_episodes * ENV.horizon


def check_horizon_truncation_is_stored_as_non_terminal(run):
    assert len(run.added) == CFG.total_steps
    assert [t for t in run.added if t[4]] == []          # the patrol never terminates
    # the last transition of each episode is the truncated one: stored with d = 0
    ends = [k * ENV.horizon - 1 for k in range(1, CFG.total_steps // ENV.horizon + 1)]
    assert all(run.added[i][4] is False for i in ends)


def check_truncated_transitions_still_bootstrap(run):
    """At gamma > 0 a sampled truncated transition's backup is r*scale + gamma Q_targ(s',
    mu_targ(s')), not r*scale alone."""
    last_frames = {run.added[k * ENV.horizon - 1][3].tobytes()
                   for k in range(1, CFG.total_steps // ENV.horizon + 1)}
    n_checked = 0
    for batch, backup, want in run.backups:
        torch.testing.assert_close(backup, want)          # gamma, reward scale, targets
        assert torch.equal(batch.terminated, torch.zeros_like(batch.terminated))
        scaled = CFG.reward_scale * batch.reward
        for i in range(len(backup)):
            if batch.next_obs[i].numpy().tobytes() in last_frames:
                n_checked += 1
                assert abs(float(backup[i] - scaled[i])) > 1e-6
    assert n_checked > 0, "no truncated transition was ever sampled"
    gaps = torch.cat([(b - CFG.reward_scale * bt.reward).abs() for bt, b, _ in run.backups])
    assert float(gaps.min()) > 0                          # every backup bootstraps


def check_exploration_noise_reaches_the_env(run):
    acts = np.stack(run.envs[0].actions)
    n_random = CFG.learning_starts
    assert len(run.explored) == CFG.total_steps - n_random
    for (mu, eps, a), sent in zip(run.explored, acts[n_random:]):
        np.testing.assert_array_equal(sent, a)             # what was explored was sent
        np.testing.assert_array_equal(a, np.clip(mu + eps, -1, 1))
    eps = np.concatenate([e for _, e, _ in run.explored])
    assert np.all(eps != 0) and 0.1 < eps.std() < 0.6      # sigma goes 0.4 -> 0.1
    mus = np.concatenate([m for m, _, _ in run.explored])
    assert np.abs(acts[n_random:, 0] - mus).mean() > 0.05   # the env did not get mu(s) alone
    before = acts[:n_random, 0]                             # uniform random actions first
    assert before.min() >= -1 and before.max() <= 1 and before.std() > 0.3


def test_n_step_returns_reach_the_buffer_and_the_backup(monkeypatch):
    """With n_step = 3 the buffer holds (s_k, a_k, r_k + g r_k+1 + g^2 r_k+2, s_k+3, 0) for
    every k whose three rewards fall in its episode, and the backup bootstraps with g^3."""
    cfg = CFG.replace(n_step=3)
    run = _record_run(monkeypatch, cfg)
    env, H, g = run.envs[0], ENV.horizon, cfg.gamma
    rewards = np.array(env.rewards).reshape(-1, H)          # 4 episodes of 25 frames
    starts = [(e, k) for e in range(len(rewards)) for k in range(H - 2)]
    assert len(run.added) == len(starts) == 4 * 23           # 2 windows cut by each time limit
    for (e, k), (obs, action, ret, next_obs, d) in zip(starts, run.added):
        want = rewards[e, k] + g * rewards[e, k + 1] + g ** 2 * rewards[e, k + 2]
        assert ret == pytest.approx(want, rel=1e-12, abs=1e-15) and d is False
        np.testing.assert_array_equal(action, env.actions[e * H + k])
    # s' of window k is s of window k + 3 (in the same episode)
    for i in range(len(starts) - 3):
        if starts[i][0] == starts[i + 3][0]:
            np.testing.assert_array_equal(run.added[i][3], run.added[i + 3][0])
    assert run.backups
    for _, backup, want in run.backups:                     # want: reward + g^3 Q_targ
        torch.testing.assert_close(backup, want)


def _line_through(steps, values):
    """Least-squares line and its largest residual."""
    slope, intercept = np.polyfit(steps, values, 1)
    return slope, intercept, np.abs(np.polyval([slope, intercept], steps) - values).max()


def check_sigma_decays_linearly_from_learning_starts_to_the_last_step(run):
    t = np.arange(CFG.learning_starts, CFG.total_steps)
    sigma = np.array(run.sigmas)
    assert len(sigma) == len(t)
    assert sigma[0] == pytest.approx(CFG.noise_sigma)        # starts at noise_sigma
    slope, intercept, resid = _line_through(t, sigma)
    assert resid < 1e-9                                       # linear in the step
    # ... and reaches noise_sigma_final at the last step (t = total_steps)
    assert slope * CFG.total_steps + intercept == pytest.approx(CFG.noise_sigma_final)


def update_steps(cfg: TrainConfig) -> list[int]:
    """The steps t after which gradient updates run, one entry per update: every
    update_every-th step from learning_starts on, updates_per_round times."""
    return [t for t in range(cfg.learning_starts, cfg.total_steps)
            if (t + 1) % cfg.update_every == 0 for _ in range(cfg.updates_per_round)]


def check_learning_rates_decay_linearly_to_the_final_fraction(run):
    by_opt = {}
    for key, lr, t in run.lrs:
        by_opt.setdefault(key, []).append((t, lr))
    assert len(by_opt) == 2
    bases = []
    for pairs in by_opt.values():
        t, lrs = np.array(pairs).T
        assert list(t) == update_steps(CFG)   # when the loop updates, and how often
        slope, intercept, resid = _line_through(t, lrs)
        assert resid < 1e-12                  # linear in the step
        base = slope * CFG.learning_starts + intercept
        bases.append(base)                    # the configured rate at learning_starts ...
        assert (slope * CFG.total_steps + intercept) / base == pytest.approx(
            CFG.lr_final_fraction)            # ... times lr_final_fraction at the end
    assert sorted(bases) == pytest.approx(sorted([CFG.lr_actor, CFG.lr_critic]))


class Bar:
    """Stands in for the tqdm bar: counts the steps and keeps every postfix it is given."""

    def __init__(self):
        self.n, self.postfixes, self.refreshes, self.closed = 0, [], [], False

    def update(self, k):
        self.n += k

    def set_postfix(self, refresh=True, **values):
        self.refreshes.append(refresh)
        self.postfixes.append((self.n, values))

    def close(self):
        self.closed = True


def test_progress_bar_counts_every_step_and_shows_the_latest_rows(monkeypatch):
    cfg = TrainConfig(seed=3, total_steps=250, learning_starts=230, batch_size=4, c1=4, c2=4,
                      hidden=8, buffer_capacity=300, val_every=100, val_episodes=1)
    bar = Bar()
    monkeypatch.setattr(train_mod, "_progress", lambda total, enabled: bar if enabled else None)
    seen = _record_run(monkeypatch, cfg, progress=True)
    assert bar.n == cfg.total_steps and bar.closed
    assert [n for n, _ in bar.postfixes] == [100, 200, 250]   # every 100 steps and at the end
    # a new postfix waits for the bar's own redraw (at most once a second): it never forces one
    assert bar.refreshes == [False, False, False]
    fmt = lambda row: "-" if row is None else f"{row['ret']:.3f}"
    for n, values in bar.postfixes:
        rows = [r for r in seen.result.curve if r["step"] <= n]
        last = {k: next((r for r in reversed(rows) if r["kind"] == k), None) for k in ("train", "val")}
        losses = {k: [v for kk, m, v in seen.losses if kk == k and m <= n] for k in ("q", "pi")}
        want = {k: f"{losses[k][-1]:.3g}" if losses[k] else "nan" for k in ("q", "pi")}
        assert values == dict(ret=fmt(last["train"]), val=fmt(last["val"]),
                              loss_q=want["q"], loss_pi=want["pi"])


def test_constant_schedules_by_default_and_separate_encoders_train(monkeypatch, capsys):
    cfg = TrainConfig(seed=1, total_steps=40, learning_starts=20, batch_size=4, c1=4, c2=4,
                      hidden=8, buffer_capacity=50, val_every=0, val_episodes=0,
                      shared_encoder=False, deploy="online")
    torch.manual_seed(cfg.seed)
    init = train_mod.build_actor_critic(cfg).actor.encoder.state_dict()
    seen = _record_run(monkeypatch, cfg, progress=True)
    assert f"{cfg.total_steps}/{cfg.total_steps}" in capsys.readouterr().err   # the bar
    after = seen.result.ac.actor.encoder.state_dict()
    assert all(not torch.equal(after[k], init[k]) for k in init)   # the actor's own encoder
    assert set(seen.sigmas) == {cfg.noise_sigma}
    assert {lr for _, lr, _ in seen.lrs} == {cfg.lr_actor, cfg.lr_critic}
    assert seen.envs[1].seeds == []                      # val_episodes = 0: never validates
    assert seen.result.checkpoint is None and seen.saved == []      # no out_dir: nothing written


def check_episode_returns_and_validation_returns_are_the_sums_of_rewards(run):
    r = np.array(run.envs[0].rewards).reshape(-1, ENV.horizon)   # four whole episodes
    train_rows = [row for row in run.result.curve if row["kind"] == "train"]
    assert [row["step"] for row in train_rows] == [ENV.horizon * (k + 1) for k in range(len(r))]
    assert [row["episode"] for row in train_rows] == list(range(len(r)))
    np.testing.assert_allclose([row["ret"] for row in train_rows], r.sum(axis=1), rtol=1e-12)
    v = np.array(run.envs[1].rewards).reshape(-1, CFG.val_episodes, ENV.horizon).sum(axis=2)
    np.testing.assert_allclose(run.result.val_returns, v.mean(axis=1), rtol=1e-12)
    first = train_rows[0]                                  # ended before the first update
    assert first["step"] <= CFG.learning_starts
    assert np.isnan(first["loss_q"]) and np.isnan(first["loss_pi"])
    val_rows = [row for row in run.result.curve if row["kind"] == "val"]
    assert [row["ret"] for row in val_rows] == run.result.val_returns
    assert [row["step"] for row in val_rows] == VAL_STEPS
    # a validation row carries the number of training episodes finished by then, and the
    # losses of the last update before it
    assert [row["episode"] for row in val_rows] == [s // ENV.horizon for s in VAL_STEPS]
    # (a training row is written before that step's updates, a validation row after them)
    for row in val_rows + train_rows[1:]:
        assert set(row) == {"step", "episode", "kind", "ret", "loss_q", "loss_pi"}
        for kind in ("q", "pi"):
            last = [v for k, n, v in run.losses
                    if k == kind and (n <= row["step"] if row["kind"] == "val" else n < row["step"])]
            assert row[f"loss_{kind}"] == last[-1]


def check_actions_buffer_and_torch_settings_as_configured(run):
    assert all(a.dtype == np.float32 and a.shape == (1,) for a in run.envs[0].actions)
    (buf,) = run.buffers
    assert buf.capacity == CFG.buffer_capacity and len(buf) == CFG.buffer_capacity  # wrapped
    assert buf.obs.shape[1:] == (ENV.frame_size, ENV.frame_size, 3)
    assert run.flags == {(True, CFG.threads)}            # every update: deterministic, 1 thread
    t = run.result.timing
    assert set(t) == {"total", "env_steps", "updates"} and t["total"] > 0
    assert t["env_steps"] == CFG.total_steps and t["updates"] == len(update_steps(CFG))
    assert run.actor_args == [(CFG.pre_tanh_penalty, True)] * len(update_steps(CFG))


def test_make_noise_builds_the_configured_process_on_the_given_generator():
    cfg = TrainConfig(noise="ou", noise_sigma=0.3, ou_theta=0.2, ou_dt=0.5)
    n = make_noise(cfg, np.random.default_rng(5))
    assert type(n) is OUNoise and (n.size, n.theta, n.sigma, n.dt) == (1, 0.2, 0.3, 0.5)
    ref = OUNoise(1, theta=0.2, sigma=0.3, dt=0.5, rng=np.random.default_rng(5))
    np.testing.assert_array_equal([n() for _ in range(5)], [ref() for _ in range(5)])
    g = make_noise(cfg.replace(noise="gaussian"), np.random.default_rng(5))
    assert type(g) is GaussianNoise and (g.size, g.sigma) == (1, 0.3)
    ref = GaussianNoise(1, sigma=0.3, rng=np.random.default_rng(5))
    np.testing.assert_array_equal([g() for _ in range(5)], [ref() for _ in range(5)])


def test_the_loop_keeps_its_rules(tmp_path):
    """One short run, every rule checked on it. A single test (not one per rule sharing a
    fixture) so that each rule's check runs wherever the training call runs: a mutation
    tool that picks the tests covering the loop then runs all of them."""
    with pytest.MonkeyPatch.context() as mp:
        run = _record_run(mp, CFG, out_dir=tmp_path / "run")
    run.out = tmp_path / "run"
    for check in (check_training_episodes_use_seed_times_1000_plus_k,
                  check_checkpoints_are_written_at_each_validation_and_at_the_end,
                  check_validation_uses_its_own_seeds_never_evaluation_ones,
                  check_horizon_truncation_is_stored_as_non_terminal,
                  check_truncated_transitions_still_bootstrap,
                  check_exploration_noise_reaches_the_env,
                  check_sigma_decays_linearly_from_learning_starts_to_the_last_step,
                  check_learning_rates_decay_linearly_to_the_final_fraction,
                  check_episode_returns_and_validation_returns_are_the_sums_of_rewards,
                  check_actions_buffer_and_torch_settings_as_configured):
        check(run)
