"""The two frozen configs: `PatrolConfig` (the warehouse aisle, its camera and the reward,
every field in its physical unit) and `TrainConfig` (every hyperparameter of a DDPG run).

Both validate themselves (`FrozenConfig`), so a bad value fails where it is written, not
thousands of steps later: a value of the wrong type raises `FieldTypeError` (a `TypeError`
and a `ValueError`), one out of range `ValueError`, each naming the field.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from patrolbook import ENV_ID, ENV_ID_V1
from patrolbook.seeds import MAX_TRAIN_SEED


class FrozenConfig:
    """What the frozen configs share: each validates itself where it is written (field types
    first, by ``check_field_types``, then its own ranges in ``_check_values``), and copies and
    (de)serialises the same way."""

    def __post_init__(self) -> None:
        check_field_types(self)
        self._check_values()

    def _check_values(self) -> None:
        raise NotImplementedError

    def replace(self, **changes):
        """A copy with some fields changed (validated like any other)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict):
        return cls(**known_fields(cls, d))  # pairs given as lists (JSON) become tuples


@dataclass(frozen=True)
class PatrolConfig(FrozenConfig):
    # --- the aisle (metres) -------------------------------------------------------
    aisle_length: float = 40.0
    """Length of the aisle along the rail, m. The robot patrols between its ends."""
    aisle_width: float = 4.0
    """Width of the walkable floor between the two shelving rows, m."""
    shelf_depth: float = 1.0
    """Depth of each shelving row, m (drawn in the overview; walls for the people)."""

    # --- the camera ---------------------------------------------------------------
    w_fov: float = 4.0
    """Side of the square floor footprint the camera sees, m (`w_FOV` of the paper's Eq. 2)."""
    frame_size: int = 64
    """Camera frame side, pixels. The frame is `frame_size` x `frame_size` RGB uint8."""
    fps: float = 10.0
    """Camera frame rate, frames/s. One environment step is one frame, 1/fps seconds."""
    antialias: bool = True
    """Draw people with anti-aliased edges (cv2.LINE_AA). The edges add grey levels and so
    change E_f: a change of it is a different camera."""

    # --- the robot ----------------------------------------------------------------
    v_min: float = 0.25
    """Slowest patrol speed, m/s (action -1)."""
    v_max: float = 2.0
    """Fastest patrol speed, m/s (action +1)."""
    a_max: float = 0.5
    """Largest acceleration and braking of the robot, m/s^2: the speed changes by at most
    a_max / fps per frame. Used by the physical patrol (PatrolAisle-v1) only; the
    memoryless one (v0) sets any commanded speed at once."""

    # --- the reward (the paper's Eq. 2) --------------------------------------------
    e_d: float = 0.013
    """Desired new information per frame, bits per pixel like `E_f`: the `E_d` of Eq. 2."""

    # --- episodes -----------------------------------------------------------------
    horizon: int = 700
    """Steps per episode (frames). Episodes are truncated here, never terminated. 70 s at
    10 fps; one pass along the rail (36 m at the defaults) takes 180 steps at v_max."""
    physics_substeps: int = 2
    """Fixed physics steps per frame; the physics step is 1 / (fps * physics_substeps) s.
    At the defaults (0.05 s) a walker moves 3 cm per step, far less than its 22 cm radius."""

    # --- people -------------------------------------------------------------------
    n_zones: int = 3
    """Crowd zones per episode, redrawn from the seed at every reset."""
    zone_length: float = 4.0
    """Length of a crowd zone along the aisle, m."""
    zone_gap: float = 4.0
    """Least empty floor between two zones, and between a zone and an aisle end, m."""
    people_per_zone: tuple[int, int] = (6, 10)
    """Inclusive range of the number of people gathered in one zone."""
    n_wanderers: int = 2
    """Visitors who walk the whole aisle, not bound to a zone."""
    person_radius: float = 0.22
    """Radius of a person seen from above (shoulders), m."""
    walk_speed: float = 0.6
    """Preferred walking speed of people, m/s."""
    steer_tau: float = 0.5
    """Time constant with which a person's velocity relaxes to the desired one, s."""
    person_mass: float = 70.0
    """Mass of a person, kg."""
    worker_share: float = 0.6
    """Share of workers (hi-vis) among the people of a crowd zone; the rest are visitors."""
    dwell_time: tuple[float, float] = (1.0, 6.0)
    """Range of the time a person stands at a spot before walking to the next, s."""
    arrive_radius: float = 0.3
    """Distance to its target at which a person has arrived, m."""
    slow_radius: float = 0.5
    """Distance over which a person slows down before its target (arrive behaviour), m."""

    def _check_values(self) -> None:
        _check_positive(self, "aisle_length", "aisle_width", "shelf_depth", "w_fov",
                        "fps", "v_max", "e_d", "zone_length", "person_radius",
                        "walk_speed", "steer_tau", "person_mass", "arrive_radius",
                        "slow_radius")
        _check_positive(self, "frame_size", "horizon", "physics_substeps")
        _check_nonnegative(self, "v_min", "zone_gap", "n_zones", "n_wanderers")
        _check_positive(self, "a_max")
        if self.v_min >= self.v_max:
            raise ValueError(f"v_min ({self.v_min}) must be below v_max ({self.v_max}), m/s")
        if self.frame_size < 8:
            raise ValueError(f"frame_size ({self.frame_size}) must be at least 8 pixels")
        if self.w_fov > self.aisle_length:
            raise ValueError(f"w_fov ({self.w_fov} m) must not exceed aisle_length "
                             f"({self.aisle_length} m)")
        lo, hi = self.people_per_zone
        if not (0 <= lo <= hi):
            raise ValueError(f"people_per_zone {self.people_per_zone} must be 0 <= min <= max")
        needed = self.n_zones * self.zone_length + (self.n_zones + 1) * self.zone_gap
        if needed > self.aisle_length:
            raise ValueError(f"n_zones, zone_length and zone_gap need {needed} m of aisle, "
                             f"but aisle_length is {self.aisle_length} m")
        if self.w_fov > self.aisle_width + 2 * self.shelf_depth:
            raise ValueError(f"w_fov ({self.w_fov} m) must not exceed the aisle's full width, "
                             f"aisle_width + 2 * shelf_depth = "
                             f"{self.aisle_width + 2 * self.shelf_depth} m")
        if not 0.0 <= self.worker_share <= 1.0:
            raise ValueError(f"worker_share ({self.worker_share}) must lie in [0, 1]")
        t0, t1 = self.dwell_time
        if not (0.0 <= t0 <= t1 and math.isfinite(t1)):
            raise ValueError(f"dwell_time {self.dwell_time} must be 0 <= min <= max, in s")
        if 2 * self.person_radius >= self.aisle_width:
            raise ValueError(f"person_radius ({self.person_radius} m) does not fit the "
                             f"aisle_width ({self.aisle_width} m)")

    # --- derived quantities ---------------------------------------------------------
    @property
    def dt(self) -> float:
        """The fixed physics step, s."""
        return 1.0 / (self.fps * self.physics_substeps)

    @property
    def px_per_m(self) -> float:
        """Camera resolution on the floor, pixels per metre."""
        return self.frame_size / self.w_fov


def _check_positive(cfg: PatrolConfig, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not math.isfinite(value) or value <= 0:
            raise ValueError(f"{name} must be a positive finite number, got {value!r}")


def _check_nonnegative(cfg: PatrolConfig, *names: str) -> None:
    for name in names:
        value = getattr(cfg, name)
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be a non-negative finite number, got {value!r}")


@dataclass(frozen=True)
class TrainConfig(FrozenConfig):
    """Every hyperparameter of a DDPG run. Validated: a value of the wrong type raises
    ``FieldTypeError`` (a TypeError and a ValueError), one out of range ValueError, each
    naming the field."""

    env_id: str = ENV_ID
    """The patrol trained on: ``patrolbook/PatrolAisle-v0`` (memoryless) or ``-v1``
    (physical: the nets take its image and speed, see ``nets.RailEncoder``). Stored in the
    checkpoint with the rest of the config, so it is part of the run-cache key."""
    seed: int = 0
    """Seeds torch, numpy and the training episodes (``seed*1000 + k``). 0..89."""
    total_steps: int = 4_000
    """Environment steps (frames) of training."""
    learning_starts: int = 500
    """Steps of uniform random actions before the first update (fills the buffer)."""
    batch_size: int = 32
    """Transitions per gradient update, drawn uniformly from the replay buffer."""
    update_every: int = 1
    """Env steps between update rounds."""
    updates_per_round: int = 1
    """Gradient updates (critic + actor) per round: update ratio = this / update_every."""
    gamma: float = 0.0
    """Discount of the critic's backup, in [0, 1]. 0: the critic regresses the scaled
    reward alone and the target networks are never evaluated."""
    n_step: int = 1
    """Rewards summed before the backup bootstraps (n-step returns): the critic regresses
    ``sum_{j<n} gamma^j r_{t+j} + gamma^n Q_targ(s_{t+n}, .)``. 1 = DDPG's one-step backup."""
    polyak: float = 0.99
    """Target networks: theta_targ <- polyak theta_targ + (1 - polyak) theta. Kept even
    at gamma = 0, where they are the Polyak average of the nets (see ``deploy``)."""
    deploy: str = "target"
    """Which weights the run returns and the checkpoint marks as the policy: "online"
    (the trained nets) or "target" (their Polyak average). Both are saved."""
    lr_actor: float = 3e-3
    """Adam step size of the actor head (its encoder is the critic's when shared)."""
    lr_critic: float = 3e-3
    """Adam step size of the critic (and of the shared encoder)."""
    lr_final_fraction: float = 1.0
    """Both learning rates decay linearly from learning_starts to the last step, down to
    this fraction (1 = constant)."""
    reward_scale: float = 100.0
    """The critic regresses reward_scale * r, so that its targets are of order one."""
    pre_tanh_penalty: float = 1e-3
    """Weight of mean u^2 in the actor loss (keeps tanh out of saturation)."""
    noise: str = "gaussian"
    """Exploration noise added to the actor's action: "gaussian" (independent per step)
    or "ou" (the paper's Ornstein-Uhlenbeck process, correlated in time)."""
    noise_sigma: float = 0.4
    """Std of the Gaussian noise, or the OU process's sigma, in action units ([-1, 1])."""
    noise_sigma_final: float | None = None
    """If set, sigma decays linearly from noise_sigma (at learning_starts) to this at the
    last step (DrQ-v2's std schedule). None = constant."""
    ou_theta: float = 0.15
    """OU pull towards 0 per unit time (the paper's noise; ``noise="ou"`` only)."""
    ou_dt: float = 1.0
    """OU time step in env steps; dt = 1 gives lag-1 autocorrelation 1 - theta."""
    buffer_capacity: int = 20_000
    """Transitions the replay buffer holds; beyond it the oldest are overwritten."""
    shared_encoder: bool = True
    """One encoder trained by the critic loss; the actor head sees detached features."""
    c1: int = 16
    """Channels of the encoder's first 2x2 stride-2 convolution."""
    c2: int = 32
    """Channels of its second (last) convolution: the maps Grad-CAM reads."""
    hidden: int = 128
    """Width of the hidden layers of the actor and critic heads."""
    last_layer_init: float = 3e-3
    """The actor's last layer starts uniform in +-this, so mu(s) starts near 0 (DDPG's 3e-3)."""
    layer_norm: bool = False
    """DrQ-v2 trunk (Linear -> LayerNorm -> Tanh) at the start of each head."""
    bilinear_critic: bool = False
    """Critic head input [h, a, a*h] instead of [h, a] (see ``nets.Critic``)."""
    val_every: int = 2_000
    """Steps between noise-free validation runs (and at the end); 0 = only at the end."""
    val_episodes: int = 1
    """Episodes per validation run (seeds ``seeds.validation_seeds``); 0 = no validation."""
    threads: int = 1
    """torch intra-op threads during the run; a run is bit-identical only for the same
    count. ``python -m bench bench_train`` times an update at 1 and 2 threads."""

    @classmethod
    def for_env(cls, env_id: str = ENV_ID, **changes) -> "TrainConfig":
        """The defaults for the patrol `env_id`, with `changes`: the class defaults on v0,
        those updated by `PHYSICAL_DEFAULTS` on v1."""
        base = PHYSICAL_DEFAULTS if env_id == ENV_ID_V1 else {}
        return cls.from_dict({**base, "env_id": env_id, **changes})

    def _check_values(self) -> None:
        ints = dict(seed=0, total_steps=1, n_step=1, learning_starts=0, batch_size=1, update_every=1,
                    updates_per_round=0, buffer_capacity=1, c1=1, c2=1, hidden=1,
                    val_every=0, val_episodes=0, threads=1)
        for name, lo in ints.items():
            if getattr(self, name) < lo:
                raise ValueError(f"TrainConfig.{name} must be an integer >= {lo}, "
                                 f"got {getattr(self, name)!r}")
        if self.seed > MAX_TRAIN_SEED:
            raise ValueError(f"TrainConfig.seed must be <= {MAX_TRAIN_SEED} (training episode "
                             f"seeds seed*1000+k stay below 90,000), got {self.seed}")
        floats = dict(gamma=(0.0, 1.0), polyak=(0.0, 1.0), lr_actor=(0.0, None),
                      lr_critic=(0.0, None), reward_scale=(0.0, None),
                      pre_tanh_penalty=(0.0, None), noise_sigma=(0.0, None),
                      lr_final_fraction=(0.0, 1.0), ou_theta=(0.0, None), ou_dt=(0.0, None),
                      last_layer_init=(0.0, None), noise_sigma_final=(0.0, None))
        for name, (lo, hi) in floats.items():
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and lo <= v <= (hi or math.inf)):
                raise ValueError(f"TrainConfig.{name} must be a finite number in "
                                 f"[{lo}, {hi if hi is not None else 'inf'}], got {v!r}")
        for name in ("lr_actor", "lr_critic", "reward_scale", "ou_theta", "ou_dt"):
            if getattr(self, name) <= 0:
                raise ValueError(f"TrainConfig.{name} must be positive, got {getattr(self, name)!r}")
        if self.env_id not in (ENV_ID, ENV_ID_V1):
            raise ValueError(f"TrainConfig.env_id must be {ENV_ID!r} or {ENV_ID_V1!r}, "
                             f"got {self.env_id!r}")
        if self.deploy not in ("online", "target"):
            raise ValueError(f"TrainConfig.deploy must be 'online' or 'target', got {self.deploy!r}")
        if self.noise not in ("ou", "gaussian"):
            raise ValueError(f"TrainConfig.noise must be 'ou' or 'gaussian', got {self.noise!r}")
        if self.noise == "ou" and self.ou_theta * self.ou_dt >= 2:
            raise ValueError("TrainConfig.ou_theta * ou_dt must be < 2 (else OU diverges)")
        if self.learning_starts >= self.total_steps:
            raise ValueError(f"TrainConfig.learning_starts ({self.learning_starts}) must be "
                             f"below total_steps ({self.total_steps})")


PHYSICAL_DEFAULTS = dict(gamma=0.98, total_steps=16_000, learning_starts=1_000, batch_size=64,
                         update_every=4, lr_actor=1e-3, lr_critic=1e-3, lr_final_fraction=0.1,
                         reward_scale=10.0, noise_sigma_final=0.1, buffer_capacity=16_000)
"""Where the physical patrol's defaults differ from the memoryless one's (measured in the
book's chapter on DDPG for the physical patrol)."""


# --- type checks shared by the configs ---------------------------------------------------
class FieldTypeError(TypeError, ValueError):
    """A value of the wrong type. Also a ValueError, so that code catching bad values as
    ValueError catches it too."""


def as_int(value, name: str) -> int:
    """An integer (Python or numpy), never a bool or a float, as a Python int."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Integral):
        raise FieldTypeError(f"{name} must be an integer, got {value!r} ({type(value).__name__})")
    return int(value)


def as_real(value, name: str) -> float:
    """A real number (int or float, Python or numpy), never a bool, a string or complex.
    Python ints and floats are kept as they are; numpy scalars become Python floats."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise FieldTypeError(f"{name} must be a real number, got {value!r} "
                             f"({type(value).__name__})")
    return value if type(value) in (int, float) else float(value)


def _as_bool(value, name: str) -> bool:
    if not isinstance(value, bool):
        raise FieldTypeError(f"{name} must be True or False, got {value!r}")
    return value


def _as_str(value, name: str) -> str:
    if not isinstance(value, str):
        raise FieldTypeError(f"{name} must be a string, got {value!r} ({type(value).__name__})")
    return value


def _pair(check):
    def as_pair(value, name: str) -> tuple:
        if (isinstance(value, (str, bytes)) or not isinstance(value, (Sequence, np.ndarray))
                or len(value) != 2):
            raise FieldTypeError(f"{name} must be a pair (a sequence of 2), got {value!r}")
        return tuple(check(v, f"{name}[{i}]") for i, v in enumerate(value))
    return as_pair


def _optional(check):
    return lambda value, name: None if value is None else check(value, name)


_CHECKS = {"int": as_int, "float": as_real, "bool": _as_bool, "str": _as_str,
           "float | None": _optional(as_real), "tuple[int, int]": _pair(as_int),
           "tuple[float, float]": _pair(as_real)}


def check_field_types(cfg) -> None:
    """Check every field of the (frozen) dataclass `cfg` against its annotation and store
    the normalised value: pairs as tuples, numpy scalars as Python numbers. Raises
    FieldTypeError naming `Class.field`."""
    for f in dataclasses.fields(cfg):
        value = getattr(cfg, f.name)
        checked = _CHECKS[f.type](value, f"{type(cfg).__name__}.{f.name}")
        if checked is not value:
            object.__setattr__(cfg, f.name, checked)


def known_fields(cls, d) -> dict:
    """`d` as keyword arguments of the dataclass `cls`; unknown names raise ValueError."""
    if not isinstance(d, Mapping):
        raise FieldTypeError(f"{cls.__name__}.from_dict needs a mapping, got {type(d).__name__}")
    unknown = set(d) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ValueError(f"unknown {cls.__name__} fields: {sorted(unknown)}")
    return dict(d)
