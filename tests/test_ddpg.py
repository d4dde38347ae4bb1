"""Unit and learning tests for patrolbook.nets and patrolbook.ddpg (fast: < 60 s on 2 cores)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from patrolbook.ddpg import (Batch, GaussianNoise, OUNoise, ReplayBuffer, actor_loss,
                             critic_loss, explore, make_target, soft_update)
from patrolbook.config import TrainConfig
from patrolbook.nets import Actor, ActorCritic, Critic, Encoder, build_actor_critic


def small_ac(shared: bool, seed: int = 0) -> ActorCritic:
    torch.manual_seed(seed)
    kw = dict(c1=8, c2=8)
    if shared:
        enc = Encoder(**kw)
        return ActorCritic(Actor(enc, hidden=16), Critic(enc, hidden=16))
    return ActorCritic(Actor(hidden=16, **kw), Critic(hidden=16, **kw))


def random_batch(B=8, hw=16, seed=0) -> Batch:
    g = torch.Generator().manual_seed(seed)
    return Batch(obs=torch.randint(0, 256, (B, hw, hw, 3), dtype=torch.uint8, generator=g),
                 action=torch.rand(B, 1, generator=g) * 2 - 1,
                 reward=torch.rand(B, generator=g),
                 next_obs=torch.randint(0, 256, (B, hw, hw, 3), dtype=torch.uint8, generator=g),
                 terminated=torch.zeros(B))


# ------------------------------------------------------------------------ networks
def test_actor_shapes_range_and_last_conv():
    ac = small_ac(shared=False)
    obs = torch.randint(0, 256, (5, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        u = ac.actor.pre_tanh(obs)
        a = ac.actor(obs)
    assert u.shape == a.shape == (5, 1)
    torch.testing.assert_close(a, torch.tanh(u))
    assert float(a.abs().max()) < 0.05, "small last-layer init: tanh starts unsaturated"
    maps = {}
    h = ac.actor.last_conv.register_forward_hook(lambda m, i, o: maps.setdefault("A", o))
    ac.actor(obs)
    h.remove()
    A = maps["A"]
    assert A.ndim == 4 and A.shape[0] == 5 and A.shape[2] >= 8 and A.shape[3] >= 8
    assert float(A.detach().min()) >= 0.0, "last_conv output is post-ReLU"
    # uint8 and float [0,255] inputs give the same result (scaling is inside the model)
    with torch.no_grad():
        torch.testing.assert_close(ac.actor(obs.float()), a)
    # gradient flows from u to the hooked maps (no detach in forward)
    A_keep = {}

    def keep(module, inputs, output):
        output.retain_grad()
        A_keep["A"] = output

    h = ac.actor.last_conv.register_forward_hook(keep)
    ac.actor.pre_tanh(obs).sum().backward()
    h.remove()
    assert A_keep["A"].grad is not None and float(A_keep["A"].grad.abs().sum()) > 0


def test_critic_shape():
    ac = small_ac(shared=True)
    b = random_batch()
    assert ac.critic(b.obs, b.action).shape == (8, 1)
    assert ac.critic(b.obs, b.action.reshape(-1)).shape == (8, 1)


# ------------------------------------------------------------------------ critic loss
@pytest.mark.parametrize("gamma", [0.0, 0.9])
def test_critic_target_shape_and_value(gamma):
    ac = small_ac(shared=False)
    targ = make_target(ac)
    b = random_batch(B=8)
    loss_q, info = critic_loss(ac.critic, targ.actor, targ.critic, b, gamma=gamma, reward_scale=2.0)
    assert info["q"].shape == info["backup"].shape == (8, 1)
    with torch.no_grad():
        q_targ = targ.critic(b.next_obs, targ.actor(b.next_obs)).reshape(-1)
        expected = 2.0 * b.reward + gamma * (1 - b.terminated) * q_targ       # (B,)
        q = ac.critic(b.obs, b.action).reshape(-1)
    torch.testing.assert_close(info["backup"].reshape(-1), expected)
    torch.testing.assert_close(loss_q, ((q - expected) ** 2).mean())
    # the broadcast trap: (B,1) - (B,) is (B,B) and gives a different number
    wrong = ((q.reshape(-1, 1) - expected) ** 2).mean()
    assert not torch.isclose(wrong, loss_q)


def test_critic_loss_refuses_a_critic_whose_q_is_flat():
    """A (B,) q against the (B, 1) backup would broadcast to (B, B) silently: refused."""
    ac = small_ac(shared=False)
    targ = make_target(ac)
    flat = ac.critic.q_from_features
    ac.critic.q_from_features = lambda h, a: flat(h, a).reshape(-1)
    with pytest.raises(AssertionError):
        critic_loss(ac.critic, targ.actor, targ.critic, random_batch(B=8), gamma=0.0)


def test_terminated_stops_bootstrap_truncation_does_not():
    ac = small_ac(shared=False)
    targ = make_target(ac)
    b = random_batch(B=4)
    b_term = Batch(b.obs, b.action, b.reward, b.next_obs, torch.ones(4))
    _, info = critic_loss(ac.critic, targ.actor, targ.critic, b_term, gamma=0.99)
    torch.testing.assert_close(info["backup"].reshape(-1), b.reward)
    _, info = critic_loss(ac.critic, targ.actor, targ.critic, b, gamma=0.99)  # truncated: d=0
    assert not torch.allclose(info["backup"].reshape(-1), b.reward)


# ------------------------------------------------------------------------ actor loss
@pytest.mark.parametrize("shared", [True, False])
def test_actor_loss_trains_only_what_it_should(shared):
    ac = small_ac(shared=shared)
    b = random_batch()
    loss_pi, info = actor_loss(ac.actor, ac.critic, b.obs, pre_tanh_penalty=0.1)
    loss_pi.backward()
    assert all(p.grad is not None for p in ac.actor.head.parameters())
    enc_grads = [p.grad for p in ac.actor.encoder.parameters()]
    if shared:  # DrQ-v2: the shared encoder is trained by the critic loss only
        assert all(g is None for g in enc_grads)
    else:
        assert all(g is not None for g in enc_grads)
    with torch.no_grad():
        u = ac.actor.pre_tanh(b.obs)
        expected = -ac.critic(b.obs, torch.tanh(u)).mean() + 0.1 * (u ** 2).mean()
    torch.testing.assert_close(loss_pi, expected)


def test_actor_loss_penalty_and_info_with_u_of_order_one():
    ac = small_ac(shared=True)
    with torch.no_grad():
        ac.actor.head[-1].weight.mul_(300.0)               # u of order 1, not 1e-3
    b = random_batch()
    with torch.no_grad():
        u = ac.actor.pre_tanh(b.obs)
        q_pi = ac.critic(b.obs, torch.tanh(u))
    assert float(u.abs().mean()) > 0.1
    loss0, info = actor_loss(ac.actor, ac.critic, b.obs, pre_tanh_penalty=0.0)
    loss2, _ = actor_loss(ac.actor, ac.critic, b.obs, pre_tanh_penalty=2.0)
    torch.testing.assert_close(loss2 - loss0, 2.0 * (u ** 2).mean())
    torch.testing.assert_close(info["u"], u)
    torch.testing.assert_close(info["q_pi"], q_pi)


def test_critic_loss_at_gamma_zero_never_evaluates_the_targets():
    ac = small_ac(shared=False)

    def refuse(*args):
        raise AssertionError("target network evaluated at gamma = 0")
    b = random_batch()
    _, info = critic_loss(ac.critic, refuse, refuse, b, gamma=0.0, reward_scale=3.0)
    torch.testing.assert_close(info["backup"].reshape(-1), 3.0 * b.reward)


# ------------------------------------------------------------------------ soft update
def test_soft_update_arithmetic():
    src, tgt = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = [p.detach().clone() for p in tgt.parameters()]
    soft_update(tgt, src, polyak=0.9)
    for p_t, p0, p_s in zip(tgt.parameters(), before, src.parameters()):
        torch.testing.assert_close(p_t, 0.9 * p0 + 0.1 * p_s)
        assert not p_t.requires_grad or p_t.grad is None
    soft_update(tgt, src, polyak=0.0)
    for p_t, p_s in zip(tgt.parameters(), src.parameters()):
        torch.testing.assert_close(p_t, p_s)
    with pytest.raises(ValueError):
        soft_update(tgt, src, polyak=1.5)


def test_soft_update_shared_encoder_applied_once():
    ac = small_ac(shared=True)
    targ = make_target(ac)
    assert targ.actor.encoder is targ.critic.encoder, "deepcopy keeps the encoder shared"
    w0 = targ.actor.encoder.conv1.weight.detach().clone()
    with torch.no_grad():
        ac.actor.encoder.conv1.weight.add_(1.0)
    soft_update(targ, ac, polyak=0.5)
    torch.testing.assert_close(targ.actor.encoder.conv1.weight, w0 + 0.5)  # not w0 + 0.75


@pytest.mark.parametrize("shared", [True, False])
def test_targets_equal_at_init_and_differ_after_updates(shared):
    ac = small_ac(shared=shared)
    targ = make_target(ac)
    for p, pt in zip(ac.parameters(), targ.parameters()):
        assert torch.equal(p, pt)
        assert not pt.requires_grad
    opt = torch.optim.Adam(ac.parameters(), lr=1e-2)
    b = random_batch()
    for _ in range(3):
        loss_q, info = critic_loss(ac.critic, targ.actor, targ.critic, b, gamma=0.9)
        loss_pi, _ = actor_loss(ac.actor, ac.critic, b.obs, critic_features=info["features"])
        opt.zero_grad()
        (loss_q + loss_pi).backward()
        opt.step()
        soft_update(targ, ac, polyak=0.9)
    diffs = [float((p - pt).detach().abs().max()) for p, pt in zip(ac.parameters(), targ.parameters())]
    assert max(diffs) > 0
    assert all(torch.isfinite(pt).all() for pt in targ.parameters())


# ------------------------------------------------------------------------ buffer
def test_buffer_uint8_storage_wraparound_and_memory():
    buf = ReplayBuffer(obs_shape=(4, 4, 3), capacity=5)
    assert buf.obs.dtype == np.uint8 and buf.next_obs.dtype == np.uint8
    assert buf.nbytes == 2 * 5 * 48 + 5 * (4 + 4 + 4)
    for i in range(7):
        o = np.full((4, 4, 3), i, np.uint8)
        buf.add(o, [i / 10], float(i), o + 1, terminated=False)
    assert len(buf) == 5 and buf.ptr == 2
    assert sorted(buf.reward.tolist()) == [2, 3, 4, 5, 6]          # 0 and 1 overwritten
    assert buf.obs[0, 0, 0, 0] == 5 and buf.obs[1, 0, 0, 0] == 6
    b = buf.sample(16, np.random.default_rng(0))
    assert b.obs.dtype == torch.uint8 and b.obs.shape == (16, 4, 4, 3)
    assert b.action.shape == (16, 1) and b.reward.shape == (16,) and b.terminated.shape == (16,)
    # each sample is a consistent transition
    torch.testing.assert_close(b.obs[:, 0, 0, 0].float(), b.reward)
    torch.testing.assert_close(b.next_obs[:, 0, 0, 0].float(), b.reward + 1)
    with pytest.raises(TypeError, match="^obs must be uint8 images, got float32$"):
        buf.add(np.zeros((4, 4, 3), np.float32), [0], 0.0, np.zeros((4, 4, 3), np.uint8), False)
    with pytest.raises(ValueError, match="^cannot sample from an empty ReplayBuffer$"):
        ReplayBuffer(obs_shape=(4, 4, 3), capacity=5).sample(1, np.random.default_rng(0))


def test_buffer_stores_terminal_flags_and_actions_of_any_layout():
    buf = ReplayBuffer(obs_shape=(2, 2, 3), capacity=4, act_dim=2)
    o = np.zeros((2, 2, 3), np.uint8)
    buf.add(o, np.array([[0.25, -0.5]]), 1.0, o, terminated=True)     # (1, 2) action
    b = buf.sample(3, np.random.default_rng(0))                      # a one-entry buffer
    assert torch.equal(b.terminated, torch.ones(3))
    assert torch.equal(b.action, torch.tensor([[0.25, -0.5]] * 3))
    buf.add(o, (0.75, 1.0), 0.0, o, terminated=False)
    np.testing.assert_array_equal(buf.terminated[:2], [1.0, 0.0])
    np.testing.assert_array_equal(buf.action[1], [0.75, 1.0])


def test_buffer_default_capacity_memory_as_documented():
    buf = ReplayBuffer()
    assert buf.capacity == 20_000
    assert buf.obs.nbytes + buf.next_obs.nbytes == 2 * 20_000 * 64 * 64 * 3 == 491_520_000


def test_buffer_sampling_is_uniform_and_seeded():
    buf = ReplayBuffer(obs_shape=(1, 1, 3), capacity=10)
    for i in range(10):
        buf.add(np.zeros((1, 1, 3), np.uint8), [0.0], float(i), np.zeros((1, 1, 3), np.uint8), False)
    r = buf.sample(20_000, np.random.default_rng(1)).reward.numpy().astype(int)
    counts = np.bincount(r, minlength=10)
    # chi-square with 9 dof; 99.9 % quantile is 27.9
    chi2 = ((counts - 2000) ** 2 / 2000).sum()
    assert chi2 < 27.9, counts
    r2 = buf.sample(20_000, np.random.default_rng(1)).reward.numpy().astype(int)
    assert np.array_equal(r, r2)


# ------------------------------------------------------------------------ noise
def test_ou_mean_reversion_and_stationary_variance():
    ou = OUNoise(1, theta=0.15, sigma=0.2, dt=1.0, rng=np.random.default_rng(0), x0=3.0)
    first = np.array([ou()[0] for _ in range(60)])
    # from x0 = 3 the mean decays like 3 (1 - theta dt)^n
    assert abs(first[-1]) < 1.0 < first[0]
    ou = OUNoise(1, theta=0.15, sigma=0.2, dt=1.0, rng=np.random.default_rng(0))
    x = np.array([ou()[0] for _ in range(40_000)])
    assert abs(x.mean()) < 0.05
    assert ou.stationary_var == pytest.approx(0.04 / (0.15 * 1.85))
    # continuous-time formula sigma^2 / (2 theta) is the theta*dt -> 0 limit
    assert OUNoise(theta=0.15, sigma=0.2, dt=1e-3).stationary_var == pytest.approx(0.04 / 0.3, rel=1e-3)
    rho = np.corrcoef(x[:-1], x[1:])[0, 1]
    assert rho == pytest.approx(1 - 0.15, abs=0.02)
    ou.reset()
    assert ou.x[0] == 0.0
    with pytest.raises(ValueError):
        OUNoise(theta=-1.0)


def test_ou_one_step_by_hand_at_dt_below_one():
    """x1 = x0 + theta (mu - x0) dt + sigma sqrt(dt) z, with z the generator's first draw.
    At dt = 1 sqrt(dt) = dt; at dt = 0.25 they differ by a factor of 2."""
    theta, sigma, dt, mu, x0 = 0.3, 0.5, 0.25, 0.2, 1.0
    ou = OUNoise(1, theta=theta, sigma=sigma, dt=dt, mu=mu, x0=x0, rng=np.random.default_rng(7))
    z = np.random.default_rng(7).standard_normal(2)
    x1 = x0 + theta * (mu - x0) * dt + sigma * np.sqrt(dt) * z[0]
    x2 = x1 + theta * (mu - x1) * dt + sigma * np.sqrt(dt) * z[1]
    first = ou()
    assert first.dtype == np.float32 and first.shape == (1,)
    assert first[0] == pytest.approx(x1, rel=1e-6)
    assert ou()[0] == pytest.approx(x2, rel=1e-6)
    ou.reset()
    assert ou.x[0] == x0


@pytest.mark.parametrize("theta, dt", [(0.15, 1.0), (0.3, 0.5)])
def test_ou_stationary_variance_is_the_discrete_one(theta, dt):
    """The sample variance of many stationary chains matches the discrete recursion's
    variance sigma^2 / (theta (2 - theta dt)) to 2 %, which rules out the continuous
    sigma^2 / (2 theta) (7.5 % lower at theta dt = 0.15, both cases here) and a noise term
    scaled by dt instead of sqrt(dt) (variance times dt: half at dt = 0.5).

    Tolerance: 4,000 independent chains, 200 steps each after a burn-in of 200
    (rho^200 < 1e-6). For an AR(1) series the variance estimate's relative standard error
    is about sqrt(2 (1 + rho^2) / ((1 - rho^2) N)); with N = 800,000 and rho >= 0.85 that is
    at most 0.4 %, so 2 % is five standard errors (a false failure is out of reach, and the
    seed is fixed) while the alternatives lie further out than the test's margin."""
    sigma = 0.2
    ou = OUNoise(4000, theta=theta, sigma=sigma, dt=dt, rng=np.random.default_rng(0))
    for _ in range(200):
        ou()
    x = np.stack([ou() for _ in range(200)]).astype(np.float64)
    assert abs(np.corrcoef(x[:, 0], x[:, 1])[0, 1]) < 0.5     # the chains are independent
    discrete = sigma ** 2 / (theta * (2 - theta * dt))
    continuous = sigma ** 2 / (2 * theta)
    rho = 1 - theta * dt
    rel_se = np.sqrt(2 * (1 + rho ** 2) / ((1 - rho ** 2) * x.size))
    assert rel_se < 0.004
    gap = discrete / continuous - 1
    assert gap > 0.08                                      # the two are told apart ...
    assert x.var() == pytest.approx(discrete, rel=0.02)    # ... at this tolerance
    assert abs(x.var() / continuous - 1) > 0.02 + 0.005
    assert ou.stationary_var == pytest.approx(discrete)
    lag1 = np.mean([np.corrcoef(x[:-1, i], x[1:, i])[0, 1] for i in range(0, 4000, 40)])
    assert lag1 == pytest.approx(rho, abs=0.02)


def test_gaussian_noise_and_clipping():
    n = GaussianNoise(1, sigma=0.3, rng=np.random.default_rng(0))
    x = np.array([n()[0] for _ in range(20_000)])
    assert abs(x.mean()) < 0.02 and x.std() == pytest.approx(0.3, rel=0.05)
    a = explore(np.array([0.9], np.float32), np.array([0.5], np.float32))
    assert a.dtype == np.float32 and a[0] == 1.0
    assert explore([-0.9], [-0.5])[0] == -1.0
    assert explore([0.1], [0.2])[0] == pytest.approx(0.3)
    big = OUNoise(1, theta=0.15, sigma=5.0, rng=np.random.default_rng(0))
    acts = np.array([explore([0.0], big())[0] for _ in range(500)])
    assert acts.min() == -1.0 and acts.max() == 1.0


def test_explore_adds_in_float32_whatever_the_operands_dtype():
    """The noise comes from numpy in float64 and the actor's output is float32: both are
    rounded to float32 before the sum, as the docstring says. Summing in float64 and rounding
    once would differ in the last bit for these operands (found by search)."""
    for mu, eps in ((np.float32(0.22965544), -0.21968020641103547),
                    (0.3631789223498866, np.float32(-0.09489005))):
        want = np.float32(mu) + np.float32(eps)
        assert explore([mu], [eps])[0] == want
        assert np.float32(np.float64(mu) + np.float64(eps)) != want   # the case is a real one


# ------------------------------------------------------------------------ learning
def bandit_obs(b: np.ndarray, hw: int = 8) -> np.ndarray:
    """Grey images whose brightness level b in [0,1] is the context."""
    v = np.round(b * 255).astype(np.uint8)
    return np.broadcast_to(v[:, None, None, None], (len(b), hw, hw, 3)).copy()


def bandit_optimum(obs: torch.Tensor) -> torch.Tensor:
    return 1.2 * obs[:, 0, 0, 0].float().div(255).reshape(-1, 1) - 0.6


@pytest.fixture(autouse=True)
def one_thread():
    """Tiny nets: one thread is faster (measured 7.6 vs 109 ms CPU per update with 2
    threads on a shared 2-core machine, where OpenMP workers spin-wait)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_ddpg_learns_contextual_bandit():
    """One-step contextual bandit: r = -|a - a*(s)|, a*(s) = 1.2 b - 0.6 from the image's
    brightness b. DDPG (gamma = 0, terminated) must get every test context within 0.05
    of a* in <= 2000 updates; the untrained actor must not."""
    torch.manual_seed(0)
    rng = np.random.default_rng(0)
    enc = Encoder(c1=8, c2=8)
    ac = ActorCritic(Actor(enc, hidden=32), Critic(enc, hidden=32))
    targ = make_target(ac)
    opt_q = torch.optim.Adam(list(enc.parameters()) + list(ac.critic.head.parameters()), lr=3e-3)
    opt_pi = torch.optim.Adam(ac.actor.head.parameters(), lr=3e-3)
    noise = GaussianNoise(1, sigma=0.5, rng=rng)
    buf = ReplayBuffer(obs_shape=(8, 8, 3), capacity=5000)

    test_obs = torch.from_numpy(bandit_obs(np.linspace(0, 1, 21)))
    a_star = bandit_optimum(test_obs)
    with torch.no_grad():
        err0 = float((ac.actor(test_obs) - a_star).abs().max())
    assert err0 > 0.05, "the untrained actor must fail the check"

    for step in range(2000):
        o = bandit_obs(rng.uniform(0, 1, 1))
        with torch.no_grad():
            a = ac.actor(torch.from_numpy(o)).numpy()[0]
        a = explore(a, noise())
        r = -abs(float(a[0]) - float(bandit_optimum(torch.from_numpy(o))[0, 0]))
        buf.add(o[0], a, r, o[0], terminated=True)
        if len(buf) < 64:
            continue
        b = buf.sample(64, rng)
        loss_q, info = critic_loss(ac.critic, targ.actor, targ.critic, b, gamma=0.0)
        opt_q.zero_grad(set_to_none=True)
        loss_q.backward()
        opt_q.step()
        loss_pi, _ = actor_loss(ac.actor, ac.critic, b.obs, critic_features=info["features"])
        opt_pi.zero_grad(set_to_none=True)
        loss_pi.backward()
        opt_pi.step()
        soft_update(targ, ac, polyak=0.99)
    with torch.no_grad():
        err = float((ac.actor(test_obs) - a_star).abs().max())
    assert err < 0.05, f"DDPG max |a - a*| = {err:.3f} after 2000 updates"


@pytest.mark.parametrize("shared", [True, False])
def test_q_of_policy_is_q_at_mu_with_one_encoder_pass_when_shared(shared):
    from patrolbook.ddpg import q_of_policy
    torch.manual_seed(0)
    ac = build_actor_critic(TrainConfig(c1=4, c2=4, hidden=8, shared_encoder=shared))
    obs = torch.randint(0, 256, (5, 16, 16, 3), dtype=torch.uint8)
    passes = []
    for enc in {id(m): m for m in (ac.actor.encoder, ac.critic.encoder)}.values():
        enc.register_forward_hook(lambda *_: passes.append(1))
    with torch.no_grad():
        q = q_of_policy(ac.actor, ac.critic, obs)
        n = len(passes)
        expected = ac.critic(obs, ac.actor(obs))
    assert q.shape == (5, 1) and torch.equal(q, expected)
    assert n == (1 if shared else 2)


def test_q_of_policy_takes_any_critic_of_obs_and_action():
    from patrolbook.ddpg import q_of_policy

    class Plain(torch.nn.Module):  # no encoder attribute: called as critic(obs, actor(obs))
        def forward(self, obs, a):
            return obs.float().mean(dim=(1, 2, 3)).reshape(-1, 1) + a

    torch.manual_seed(0)
    ac = build_actor_critic(TrainConfig(c1=4, c2=4, hidden=8))
    obs = torch.randint(0, 256, (3, 8, 8, 3), dtype=torch.uint8)
    with torch.no_grad():
        assert torch.equal(q_of_policy(ac.actor, Plain(), obs), Plain()(obs, ac.actor(obs)))


def test_n_step_returns_sum_the_window_and_flush_only_at_termination():
    from patrolbook.ddpg import NStepReturns
    one = NStepReturns(1, 0.9)
    assert one.push("s0", "a0", 2.0, "s1", False, False) == [("s0", "a0", 2.0, "s1", False)]
    w = NStepReturns(3, 0.5)
    assert w.push("s0", "a0", 1.0, "s1", False, False) == []
    assert w.push("s1", "a1", 2.0, "s2", False, False) == []
    assert w.push("s2", "a2", 4.0, "s3", False, False) == [("s0", "a0", 1 + 1 + 1, "s3", False)]
    # termination: the full window closes, then the open ones with d = 1 and fewer rewards
    assert w.push("s3", "a3", 8.0, "s4", True, False) == [
        ("s1", "a1", 2 + 2 + 2, "s4", True), ("s2", "a2", 4 + 4, "s4", True),
        ("s3", "a3", 8.0, "s4", True)]
    assert len(w.window) == 0
    # truncation: the windows the time limit cut short are dropped
    w.push("t0", "b0", 1.0, "t1", False, False)
    assert w.push("t1", "b1", 1.0, "t2", False, True) == [] and len(w.window) == 0
    with pytest.raises(ValueError, match="n must be >= 1"):
        NStepReturns(0, 0.9)
