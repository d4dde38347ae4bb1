"""DDPG building blocks: replay buffer, exploration noise, losses, soft update.

Each function is one line of Spinning Up's DDPG pseudocode, and is unit-tested in
``tests/test_ddpg.py``. The loop that strings them together is ``patrolbook.train``.

Pseudocode line                                  | here
-------------------------------------------------|------------------------------------
store (s, a, r, s', d) in replay buffer D        | ``ReplayBuffer.add`` (via ``NStepReturns``)
sample a batch B from D                          | ``ReplayBuffer.sample``
a = clip(mu(s) + eps, a_low, a_high)             | ``explore`` with ``OUNoise``/``GaussianNoise``
y = r + gamma (1 - d) Q_targ(s', mu_targ(s'))    | ``critic_loss`` (``backup``)
min  mean (Q(s,a) - y)^2                         | ``critic_loss`` (``loss_q``)
max  mean Q(s, mu(s))                            | ``actor_loss`` (``loss_pi``)
theta_targ <- polyak theta_targ + (1-polyak) theta | ``soft_update``

``d`` is *terminated*, never *truncated*: a time limit is not a property of the
state, so a truncated transition still bootstraps from ``s'`` (as in
Stable-Baselines3). The patrol environment never terminates.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from patrolbook.nets import Actor, ActorCritic, Critic

__all__ = [
    "Batch", "ReplayBuffer", "NStepReturns", "OUNoise", "GaussianNoise", "explore",
    "critic_loss", "q_of_policy", "actor_loss", "soft_update",
]


# --------------------------------------------------------------------------- buffer
@dataclass(frozen=True)
class Batch:
    """A sampled minibatch; ``obs``/``next_obs`` stay uint8 (the nets scale them).

    On the physical patrol an observation is a dict (``"image"`` (B,H,W,C) uint8,
    ``"speed"`` (B,1) float32) and so are ``obs`` and ``next_obs``."""

    obs: torch.Tensor | dict  # (B,H,W,C) uint8, or a dict of such tensors
    action: torch.Tensor      # (B,act_dim) float32
    reward: torch.Tensor      # (B,) float32
    next_obs: torch.Tensor | dict
    terminated: torch.Tensor  # (B,) float32, 1.0 = true terminal (no bootstrap)


class ReplayBuffer:
    """Fixed-size FIFO of transitions, preallocated numpy arrays, uint8 images.

    ``obs_shape`` is the shape of a uint8 image observation, or a gymnasium ``Dict`` space
    (one array per key, in that key's dtype: PatrolAisle-v1's image and speed); ``obs`` and
    ``next_obs`` are then dicts of arrays.

    Memory: ``2 * capacity * prod(obs_shape)`` bytes for ``obs`` and ``next_obs``
    (plus 12 bytes per transition for action, reward and terminated, float32 each, with
    ``act_dim=1``; PatrolAisle-v1's speed adds 4 bytes to each of ``obs`` and ``next_obs``).
    With the default ``capacity=20_000`` and 64x64x3 frames that is
    ``2 * 20_000 * 12_288 B = 491.5 MB`` (469 MiB); float32 storage would be 4x that.
    ``np.zeros`` commits pages lazily, so a short run touches only what it fills.
    ``next_obs`` is stored explicitly (not as ``obs[i+1]``) so that episode
    boundaries and truncation need no special cases.
    """

    def __init__(self, obs_shape=(64, 64, 3), capacity: int = 20_000, act_dim: int = 1):
        if capacity <= 0:
            raise ValueError(f"capacity must be positive, got {capacity}")
        self.capacity = int(capacity)
        self.obs = _alloc(obs_shape, capacity)
        self.next_obs = _alloc(obs_shape, capacity)
        self.action = np.zeros((capacity, act_dim), dtype=np.float32)
        self.reward = np.zeros((capacity,), dtype=np.float32)
        self.terminated = np.zeros((capacity,), dtype=np.float32)
        self.ptr = 0    # next slot to write
        self.size = 0   # number of valid transitions

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (*_arrays(self.obs), *_arrays(self.next_obs), self.action,
                                      self.reward, self.terminated))

    def add(self, obs, action, reward, next_obs, terminated) -> None:
        """Store one transition; ``terminated`` only (not truncated) stops bootstrapping."""
        image = np.asarray(obs["image"] if isinstance(self.obs, dict) else obs)
        if image.dtype != np.uint8:
            raise TypeError(f"obs must be uint8 images, got {image.dtype}")
        i = self.ptr
        _put(self.obs, i, obs)
        _put(self.next_obs, i, next_obs)
        self.action[i] = np.asarray(action, dtype=np.float32).reshape(-1)
        self.reward[i] = float(reward)
        self.terminated[i] = float(bool(terminated))
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> Batch:
        """Uniform sample with replacement from the valid transitions."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty ReplayBuffer")
        idx = rng.integers(0, self.size, size=batch_size)
        return Batch(
            obs=_take(self.obs, idx),
            action=torch.from_numpy(self.action[idx]),
            reward=torch.from_numpy(self.reward[idx]),
            next_obs=_take(self.next_obs, idx),
            terminated=torch.from_numpy(self.terminated[idx]),
        )


def _alloc(space, capacity: int):
    """Zeroed storage for `capacity` observations: an image shape gives a uint8 array, a
    gymnasium Dict space a dict of arrays."""
    if hasattr(space, "spaces"):
        return {k: np.zeros((capacity, *s.shape), dtype=s.dtype) for k, s in space.spaces.items()}
    return np.zeros((capacity, *getattr(space, "shape", space)), dtype=np.uint8)


def _put(store, i: int, obs) -> None:
    if isinstance(store, dict):
        for k, a in store.items():
            a[i] = obs[k]
    else:
        store[i] = obs


def _take(store, idx):
    if isinstance(store, dict):
        return {k: torch.from_numpy(a[idx]) for k, a in store.items()}
    return torch.from_numpy(store[idx])


def _arrays(store) -> tuple:
    return tuple(store.values()) if isinstance(store, dict) else (store,)


class NStepReturns:
    """Turns one-step transitions into n-step ones for the replay buffer.

    ``push`` takes the step ``(s_t, a_t, r_t, s_{t+1}, terminated, truncated)`` and returns
    the transitions now complete, each ``(s_k, a_k, R, s', d)`` with
    ``R = sum_{j<m} gamma^j r_{k+j}``: ``m = n`` rewards and ``s' = s_{k+n}`` for a full
    window, whose backup bootstraps with ``gamma^n``. At termination the windows still open
    are returned with ``d = 1`` (their backup is R alone). At truncation they are dropped:
    the time limit cut their n rewards short, and bootstrapping them would need a discount
    other than ``gamma^n``. With ``n = 1`` every step comes back unchanged at once.
    """

    def __init__(self, n: int, gamma: float):
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        self.n, self.gamma = int(n), float(gamma)
        self.window: deque = deque()   # (s, a, r) of the open windows' first steps

    def push(self, obs, action, reward, next_obs, terminated, truncated) -> list[tuple]:
        self.window.append((obs, action, reward))
        done = []
        if len(self.window) == self.n:
            done.append(self._close(next_obs, terminated))
        while terminated and self.window:
            done.append(self._close(next_obs, True))
        if terminated or truncated:
            self.window.clear()
        return done

    def _close(self, next_obs, terminated) -> tuple:
        obs, action, _ = self.window[0]
        ret = sum(self.gamma ** j * r for j, (_, _, r) in enumerate(self.window))
        self.window.popleft()
        return obs, action, ret, next_obs, terminated


# --------------------------------------------------------------------------- noise
class OUNoise:
    """Ornstein-Uhlenbeck process, Euler-Maruyama discretised with an explicit ``dt``.

        x <- x + theta (mu - x) dt + sigma sqrt(dt) N(0, 1)

    Continuous-time stationary variance is ``sigma^2 / (2 theta)``. The discrete
    recursion has lag-1 autocorrelation ``rho = 1 - theta dt`` and stationary variance
    ``sigma^2 dt / (1 - rho^2) = sigma^2 / (theta (2 - theta dt))``, which tends to the
    continuous value as ``theta dt -> 0``; ``stationary_var`` returns the exact discrete
    one. Beware ``dt = 1e-2`` with ``theta = 0.15`` (some libraries): rho = 0.9985, a
    slow random walk. Here one env step is ``dt = 1``.
    """

    def __init__(self, size: int = 1, *, theta: float = 0.15, sigma: float = 0.2,
                 dt: float = 1.0, mu: float = 0.0, rng: np.random.Generator | None = None,
                 x0: float | None = None):
        if theta <= 0 or dt <= 0 or sigma < 0 or theta * dt >= 2:
            raise ValueError(f"need theta>0, dt>0, sigma>=0, theta*dt<2; got {theta=}, {dt=}, {sigma=}")
        self.size, self.theta, self.sigma, self.dt, self.mu = size, theta, sigma, dt, mu
        self.rng = rng if rng is not None else np.random.default_rng()
        self.x0 = mu if x0 is None else x0
        self.reset()

    @property
    def stationary_var(self) -> float:
        return self.sigma ** 2 / (self.theta * (2.0 - self.theta * self.dt))

    def reset(self) -> None:
        self.x = np.full(self.size, self.x0, dtype=np.float64)

    def __call__(self) -> np.ndarray:
        self.x = (self.x + self.theta * (self.mu - self.x) * self.dt
                  + self.sigma * math.sqrt(self.dt) * self.rng.standard_normal(self.size))
        return self.x.astype(np.float32)


class GaussianNoise:
    """Uncorrelated N(0, sigma^2) action noise (TD3's choice); ``reset`` is a no-op."""

    def __init__(self, size: int = 1, *, sigma: float = 0.2, rng: np.random.Generator | None = None):
        if sigma < 0:
            raise ValueError(f"sigma must be >= 0, got {sigma}")
        self.size, self.sigma = size, sigma
        self.rng = rng if rng is not None else np.random.default_rng()

    @property
    def stationary_var(self) -> float:
        return self.sigma ** 2

    def reset(self) -> None:
        pass

    def __call__(self) -> np.ndarray:
        return (self.sigma * self.rng.standard_normal(self.size)).astype(np.float32)


def explore(action, eps, low: float = -1.0, high: float = 1.0) -> np.ndarray:
    """a = clip(mu(s) + eps, low, high), float32."""
    return np.clip(np.asarray(action, np.float32) + np.asarray(eps, np.float32),
                   low, high).astype(np.float32)


# --------------------------------------------------------------------------- losses
def critic_loss(critic: Critic, actor_targ: Actor, critic_targ: Critic, batch: Batch,
                gamma: float, reward_scale: float = 1.0):
    """Mean-squared Bellman error; returns ``(loss_q, info)``.

    ``backup = reward_scale * r + gamma * (1 - terminated) * Q_targ(s', mu_targ(s'))``,
    every term reshaped explicitly to (B,1): a (B,1) ``q`` against a (B,) target would
    broadcast silently to (B,B). With ``gamma == 0`` (a contextual bandit) the target
    networks are not evaluated, since the backup is exactly the scaled reward.
    ``info["features"]`` holds the critic's pooled features of ``s`` (detached), so a
    shared-encoder actor loss can reuse them.
    """
    B = batch.action.shape[0]
    h = critic.encoder(batch.obs)
    q = critic.q_from_features(h, batch.action)                       # (B,1)
    r = batch.reward.reshape(B, 1).to(q.dtype)
    d = batch.terminated.reshape(B, 1).to(q.dtype)
    with torch.no_grad():
        if gamma == 0.0:
            backup = reward_scale * r
        else:
            q_pi_targ = q_of_policy(actor_targ, critic_targ, batch.next_obs)   # (B,1)
            assert q_pi_targ.shape == (B, 1), q_pi_targ.shape
            backup = reward_scale * r + gamma * (1.0 - d) * q_pi_targ
    assert q.shape == (B, 1) and backup.shape == (B, 1), (q.shape, backup.shape)
    loss_q = ((q - backup) ** 2).mean()
    return loss_q, {"q": q.detach(), "backup": backup, "features": h.detach()}


def q_of_policy(actor: Actor, critic: Critic, obs) -> torch.Tensor:
    """``Q(s, mu(s))`` (B,1). With a shared encoder the features of ``s`` are computed once,
    not once for the actor and again for the critic."""
    enc = getattr(critic, "encoder", None)
    if enc is None or getattr(actor, "encoder", None) is not enc:
        return critic(obs, actor(obs))
    h = critic.encoder(obs)
    return critic.q_from_features(h, torch.tanh(actor.pre_tanh_from_features(h)))


def actor_loss(actor: Actor, critic: Critic, obs: torch.Tensor, pre_tanh_penalty: float = 0.0,
               critic_features: torch.Tensor | None = None):
    """``loss_pi = -mean Q(s, mu(s)) + pre_tanh_penalty * mean u^2``; returns ``(loss_pi, info)``.

    The critic's features of ``s`` are taken without gradient: only dQ/da matters for
    the policy gradient (Eq. 1), and the critic's parameters are not stepped by this
    loss. With a shared encoder (``actor.encoder is critic.encoder``, DrQ-v2) the actor
    head sees *detached* features, so the encoder is trained by the critic loss only;
    this detach is here, never in ``Actor.forward``. The optional penalty on the
    pre-tanh output ``u`` keeps tanh out of saturation: its gradient ``2 lambda u`` does
    not vanish where ``1 - tanh(u)^2`` does.
    """
    if critic_features is None:
        with torch.no_grad():
            critic_features = critic.encoder(obs)
    h_q = critic_features.detach()
    if actor.encoder is critic.encoder:
        u = actor.pre_tanh_from_features(h_q)
    else:
        u = actor.pre_tanh(obs)
    q_pi = critic.q_from_features(h_q, torch.tanh(u))                  # (B,1)
    assert q_pi.shape == u.shape == (h_q.shape[0], 1), (q_pi.shape, u.shape)
    loss_pi = -q_pi.mean() + pre_tanh_penalty * (u ** 2).mean()
    return loss_pi, {"u": u.detach(), "q_pi": q_pi.detach()}


@torch.no_grad()
def soft_update(target: nn.Module, source: nn.Module, polyak: float) -> None:
    """In place: ``theta_targ <- polyak * theta_targ + (1 - polyak) * theta``.

    Pass the whole ``ActorCritic`` (not actor and critic separately): a shared encoder
    then appears once in ``parameters()`` and is not updated twice.
    """
    if not 0.0 <= polyak <= 1.0:
        raise ValueError(f"polyak must be in [0, 1], got {polyak}")
    tp, sp = list(target.parameters()), list(source.parameters())
    if len(tp) != len(sp):
        raise ValueError("target and source have different parameter lists")
    for p_targ, p in zip(tp, sp):
        p_targ.mul_(polyak).add_(p, alpha=1.0 - polyak)
    for b_targ, b in zip(target.buffers(), source.buffers()):
        b_targ.copy_(b)


def make_target(ac: ActorCritic) -> ActorCritic:
    """A frozen deep copy (shared encoders stay shared in the copy)."""
    import copy
    targ = copy.deepcopy(ac)
    for p in targ.parameters():
        p.requires_grad_(False)
    return targ
