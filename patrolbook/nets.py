"""Actor and critic CNNs for 64x64x3 uint8 camera frames.

What the networks must see
--------------------------
The optimal action is a function of the Shannon entropy of the frame's grey-level
histogram, ``E_f = -sum_g p_g log2 p_g``. That is a *pixel-statistics* quantity: how
many pixels have which grey level, including the few intermediate levels of
anti-aliased edges. It does not depend on where things are. Two choices follow:

* **No blurring.** No pooling or averaging before the first nonlinearity: averaging
  mixes colours into new grey levels and destroys the histogram. Non-overlapping 2x2 patches
  keep every raw pixel value available to the first layer.
* **Global average pooling (GAP) into an MLP head.** Per-pixel nonlinear features
  averaged over the frame are a *soft histogram*: ``mean_ij relu(w·x_ij + b)`` counts the
  pixels whose colour lies on one side of a hyperplane. The MLP head then maps that
  histogram-like vector to a speed (or, in the critic, a value). This is the same
  structure as ``entropy = sum_g f(p_g)``.

Layout (``Encoder``), channels-last uint8 in, channels-first float inside::

    x/255 -> conv2x2 stride 2 (3->c1) -> ReLU -> conv2x2 stride 2 (c1->c2) -> ReLU
          => last-conv maps A (B, c2, 16, 16)                          <- Actor.last_conv
          -> entropy_pool: m = GAP(A), features [m, -m log m]  (B, 2 c2)
          -> MLP head

* The convs are non-overlapping 2x2 patches: each output is a learned function of raw
  pixel values (not an average, so no new grey levels are invented), at a quarter of
  the cost of a stride-1 first conv.
* ``entropy_pool`` adds ``-m_k log m_k`` to the pooled maps: with ``A^k`` a soft
  indicator of a grey level, ``m_k`` is that level's share and ``E_f`` a sum of these
  terms, so the head's job becomes nearly linear.
* The last conv's maps are 16x16 (>= 8x8 for Grad-CAM), post-ReLU, the output of a
  dedicated ``nn.ReLU(inplace=False)`` module that ``Actor.last_conv`` returns, so a
  forward hook on it sees exactly ``A^k``.

Actor and critic: one shared encoder
------------------------------------
By default (``shared_encoder=True``, as in DrQ-v2) actor and critic share one encoder,
trained by the critic loss only; the actor head sees the critic's features *detached*
inside ``patrolbook.ddpg.actor_loss`` (the update reuses the features the critic step
just computed, so the actor step adds two small MLPs and no encoder pass). The actor
must read what the critic needs, E_f, so the critic's regression target is a good
teacher for the features. ``Actor.forward`` never detaches: Grad-CAM's du/dA is the
true gradient through the encoder.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from patrolbook import ENV_ID_V1

__all__ = ["Encoder", "RailEncoder", "as_batch", "Actor", "Critic", "ActorCritic", "entropy_pool", "to_float_chw",
           "build_actor_critic"]

def to_float_chw(obs: torch.Tensor) -> torch.Tensor:
    """(B,H,W,3) uint8 or float in [0,255] -> (B,3,H,W) float32 in [0,1]."""
    if obs.ndim == 3:
        obs = obs.unsqueeze(0)
    if obs.ndim != 4 or obs.shape[-1] != 3:
        raise ValueError(f"expected obs of shape (B,H,W,3), got {tuple(obs.shape)}")
    return obs.permute(0, 3, 1, 2).to(torch.float32).div(255.0)


class Encoder(nn.Module):
    """Pixel-statistics CNN: two non-overlapping 2x2/stride-2 convs, each + ReLU, then GAP.

    conv1 sees each 2x2 patch's 12 raw values (a learned map, not an average: no colour
    is blurred into a new grey level); conv2 combines 2x2 of those. 64x64 frames give
    (B, c2, 16, 16) last-conv maps.
    """

    def __init__(self, c1: int = 16, c2: int = 32):
        super().__init__()
        self.conv1 = nn.Conv2d(3, c1, kernel_size=2, stride=2)
        self.relu1 = nn.ReLU(inplace=False)
        self.conv2 = nn.Conv2d(c1, c2, kernel_size=2, stride=2)
        self.relu2 = nn.ReLU(inplace=False)  # output = last conv feature maps A^k
        self.out_dim = 2 * c2  # entropy_pool: [m, -m log m]

    @property
    def last_conv(self) -> nn.Module:
        return self.relu2

    def feature_maps(self, obs: torch.Tensor) -> torch.Tensor:
        x = to_float_chw(obs)
        x = self.relu1(self.conv1(x))
        return self.relu2(self.conv2(x))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """(B,H,W,3) -> (B, 2*c2): pooled maps m_k and their entropy terms -m_k log m_k."""
        return entropy_pool(self.feature_maps(obs))


def entropy_pool(maps: torch.Tensor) -> torch.Tensor:
    """Global average pooling plus the entropy term of each pooled channel.

    ``m_k = mean_ij A^k_ij``; returns ``[m, -m log m]`` (B, 2K). If ``A^k`` indicates the
    pixels of one grey level, ``m_k`` is that level's share p_k and ``E_f`` is the sum
    of the second half (in nats): the head's job becomes nearly linear.
    """
    m = maps.mean(dim=(2, 3))
    return torch.cat([m, -m * torch.log(m.clamp_min(1e-6))], dim=1)


class RailEncoder(Encoder):
    """The physical patrol's encoder: v0's convs, their pooled features, where along the
    rail the features are, and the robot's speed.

    Input: a dict with ``"image"`` (B,H,W,3) and ``"speed"`` (B,1) in m/s (PatrolAisle-v1's
    observation). Output (B, 2 c2 + c2 * columns + 1): ``entropy_pool(A)``; then the
    *column profile*, A averaged across the aisle and over `columns` equal bands along it
    (4: bands of 1 m for the default 4 m footprint), so it still says how far along the
    rail a feature is (a crowd at an edge of the frame differs from one in its middle; which
    edge leads, the observation does not say); then
    the speed. The last conv and ``feature_maps`` are the parent's, so Grad-CAM hooks the
    same module.
    """

    def __init__(self, c1: int = 16, c2: int = 32, columns: int = 4):
        super().__init__(c1, c2)
        self.columns = columns
        self.out_dim = 2 * c2 + c2 * columns + 1

    def forward(self, obs: dict) -> torch.Tensor:
        maps = self.feature_maps(obs["image"])
        profile = nn.functional.adaptive_avg_pool2d(maps, (1, self.columns)).flatten(1)
        speed = obs["speed"].reshape(-1, 1).to(maps.dtype)
        return torch.cat([entropy_pool(maps), profile, speed], dim=1)


def as_batch(obs):
    """One observation as the nets' input: an image array -> an (H,W,3) tensor (the nets
    read a single image as a batch of one), a dict of arrays (PatrolAisle-v1) -> a dict of
    (1, ...) tensors."""
    if isinstance(obs, dict):
        return {k: torch.from_numpy(np.ascontiguousarray(v)).unsqueeze(0) for k, v in obs.items()}
    return torch.from_numpy(np.ascontiguousarray(obs))


def mlp(in_dim: int, hidden: int, out_dim: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(in_dim, hidden), nn.ReLU(inplace=False),
        nn.Linear(hidden, hidden), nn.ReLU(inplace=False),
        nn.Linear(hidden, out_dim),
    )


def trunk(in_dim: int, hidden: int, enabled: bool) -> nn.Module:
    """DrQ-v2's trunk: Linear -> LayerNorm -> Tanh on the pooled features (or identity).

    It gives each head well-scaled inputs whatever the scale of the pooled maps."""
    if not enabled:
        return nn.Identity()
    return nn.Sequential(nn.Linear(in_dim, hidden), nn.LayerNorm(hidden), nn.Tanh())


class Actor(nn.Module):
    """Deterministic policy mu(s) = tanh(u(s)), u = pre_tanh(s) of shape (B,1)."""

    def __init__(self, encoder: Encoder | None = None, hidden: int = 64,
                 last_layer_init: float = 3e-3, layer_norm: bool = False, **encoder_kwargs):
        super().__init__()
        self.encoder = encoder if encoder is not None else Encoder(**encoder_kwargs)
        self.trunk = trunk(self.encoder.out_dim, hidden, layer_norm)
        self.head = mlp(hidden if layer_norm else self.encoder.out_dim, hidden, 1)
        # small uniform init of the last layer: u ~ 0 at start, tanh not saturated
        nn.init.uniform_(self.head[-1].weight, -last_layer_init, last_layer_init)
        nn.init.uniform_(self.head[-1].bias, -last_layer_init, last_layer_init)

    @property
    def last_conv(self) -> nn.Module:
        """Module whose output is the last conv layer's post-ReLU maps (B,K,h,w)."""
        return self.encoder.last_conv

    def pre_tanh_from_features(self, h: torch.Tensor) -> torch.Tensor:
        return self.head(self.trunk(h))

    def pre_tanh(self, obs: torch.Tensor) -> torch.Tensor:
        """Raw speed decision u (B,1); Grad-CAM's target."""
        return self.pre_tanh_from_features(self.encoder(obs))

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.pre_tanh(obs))


class Critic(nn.Module):
    """Q(s, a) -> (B,1). The action joins the pooled image features before the MLP."""

    def __init__(self, encoder: Encoder | None = None, hidden: int = 64,
                 layer_norm: bool = False, bilinear: bool = False, **encoder_kwargs):
        super().__init__()
        self.encoder = encoder if encoder is not None else Encoder(**encoder_kwargs)
        self.trunk = trunk(self.encoder.out_dim, hidden, layer_norm)
        self.bilinear = bilinear
        f = hidden if layer_norm else self.encoder.out_dim
        self.head = mlp(2 * f + 1 if bilinear else f + 1, hidden, 1)

    def q_from_features(self, h: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        """Head input ``[f, a]``, or ``[f, a, a*f]`` when ``bilinear``: then a first-layer
        unit's kink sits at ``a = -(w.f + b) / (w'.f + w_a)``, a rational function of the
        features, as the optimum ``v* ~ 1/E_f`` is."""
        a = a.reshape(-1, 1).to(h.dtype)
        f = self.trunk(h)
        x = torch.cat([f, a, a * f], dim=1) if self.bilinear else torch.cat([f, a], dim=1)
        return self.head(x)

    def forward(self, obs: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return self.q_from_features(self.encoder(obs), a)


class ActorCritic(nn.Module):
    """Actor and critic in one module, so that ``parameters()``, ``state_dict()`` and
    ``copy.deepcopy`` treat a shared encoder once (soft updates must not apply to it
    twice)."""

    def __init__(self, actor: Actor, critic: Critic):
        super().__init__()
        self.actor = actor
        self.critic = critic

    @property
    def shared_encoder(self) -> bool:
        return self.actor.encoder is self.critic.encoder


def build_actor_critic(cfg) -> ActorCritic:
    """The actor and critic a ``TrainConfig`` describes (one shared encoder, or two):
    ``Encoder`` on the memoryless patrol, ``RailEncoder`` on the physical one."""
    kind = RailEncoder if cfg.env_id == ENV_ID_V1 else Encoder
    ln = cfg.layer_norm

    shared = kind(c1=cfg.c1, c2=cfg.c2) if cfg.shared_encoder else None

    def encoder():  # the actor's first: under a fixed seed the weights depend on the order
        return shared if shared is not None else kind(c1=cfg.c1, c2=cfg.c2)
    return ActorCritic(Actor(encoder(), hidden=cfg.hidden,
                             last_layer_init=cfg.last_layer_init, layer_norm=ln),
                       Critic(encoder(), hidden=cfg.hidden, layer_norm=ln,
                              bilinear=cfg.bilinear_critic))
