"""The gymnasium environment: world + camera + reward, behind the standard API.

One step is one camera frame. The agent sees the frame, chooses an action in [-1, 1],
which maps linearly to a speed in [v_min, v_max]; the reward scores that speed against the
entropy of the frame it was chosen on (the paper's Eq. 2, as a cost); then the world moves
on by 1/fps seconds and the next frame is rendered.

Episodes have a fixed horizon and are truncated there, never terminated: the robot turns
back at the aisle's ends, as the real one drives both ways (the environment chapter shows
what goes wrong when reaching the end terminates the episode).
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import gymnasium as gym
import numpy as np

from . import ENV_ID, ENV_ID_V1  # noqa: F401  (defined with the registration)
from .camera import Camera, render_overview
from .config import FieldTypeError, PatrolConfig
from .reward import entropy, oracle_speed, reward
from .world import World

def action_to_speed(a, cfg: PatrolConfig):
    """Linear map [-1, 1] -> [v_min, v_max] m/s."""
    if isinstance(a, float):  # the per-step path
        return cfg.v_min + (a + 1.0) * 0.5 * (cfg.v_max - cfg.v_min)
    return cfg.v_min + (np.asarray(a, dtype=np.float64) + 1.0) * 0.5 * (cfg.v_max - cfg.v_min)


def speed_to_action(v, cfg: PatrolConfig):
    """Inverse of `action_to_speed`."""
    return 2.0 * (np.asarray(v, dtype=np.float64) - cfg.v_min) / (cfg.v_max - cfg.v_min) - 1.0


def validate_action(action) -> float:
    """The action as a float in [-1, 1]. Out-of-range values are clipped (documented
    behaviour, as after exploration noise). Only real numbers are actions: a Python or
    numpy int or float, or an array of one; a bool, string, complex number or None raises
    FieldTypeError (a TypeError and a ValueError), NaN, inf and other shapes ValueError."""
    try:
        a = np.asarray(action)
    except (TypeError, ValueError):
        a = np.asarray(None)  # ragged: refused below
    if a.dtype.kind not in "iuf":
        raise FieldTypeError(f"action must be a real number or an array of one (int or float), "
                             f"got {action!r} ({type(action).__name__}, dtype {a.dtype})")
    if a.shape not in ((1,), ()):
        raise ValueError(f"action must have shape (1,) (one speed command in [-1, 1]), "
                         f"got shape {a.shape}")
    x = float(a.reshape(()) if a.shape == () else a[0])
    if not math.isfinite(x):
        raise ValueError(f"action must be finite, got {x!r}")
    return min(max(x, -1.0), 1.0)


class PatrolAisleEnv(gym.Env):
    """Rail-guided patrol robot in a warehouse aisle; its camera frame in, its speed out.

    Any `PatrolConfig` field can be passed as a keyword argument, or pass `config=`: a
    `PatrolConfig` or a dict of its fields (read by `PatrolConfig.from_dict`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, config: PatrolConfig | None = None, render_mode: str | None = None,
                 **overrides):
        if isinstance(config, Mapping):
            config = PatrolConfig.from_dict(config)
        elif not isinstance(config, (PatrolConfig, type(None))):
            raise FieldTypeError(f"config must be a PatrolConfig, a dict of its fields or None, "
                                 f"got {type(config).__name__}")
        cfg = config or PatrolConfig()
        self.cfg = cfg.replace(**overrides) if overrides else cfg
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": self.cfg.fps}
        n = self.cfg.frame_size
        self.observation_space = gym.spaces.Box(0, 255, (n, n, 3), np.uint8)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.camera = Camera(self.cfg)
        self.world: World | None = None

    # --- the gymnasium API ----------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self.world = World(self.cfg, self.np_random)
        self.t = 0
        obs = self._observe()
        return obs, self._info(speed=0.0)

    def step(self, action):
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        v = action_to_speed(validate_action(action), self.cfg)
        c = self.cfg
        r = float(reward(self._e_f, v, c.e_d, c.fps, c.w_fov))  # E_f of the frame v was chosen on
        self.world.step(v)
        self.t += 1
        obs = self._observe()
        return obs, r, False, self.t >= c.horizon, self._info(speed=v)

    def render(self):
        if self.render_mode == "rgb_array" and self.world is not None:
            return render_overview(self.world, self.camera)
        return None

    # --- observation and info ---------------------------------------------------------
    def _observe(self) -> np.ndarray:
        obs = self.camera.frame(self.world)
        self._e_f = entropy(obs)
        return obs

    def _info(self, speed: float) -> dict:
        c = self.cfg
        return {
            "entropy": self._e_f,
            "speed": speed,
            "oracle_speed": oracle_speed(self._e_f, c.e_d, c.fps, c.w_fov, c.v_min, c.v_max),
            "position": self.world.robot_x,
            "direction": self.world.direction,
        }

    # --- ground truth, for scoring policies and explanations -------------------------
    @property
    def crowd_zones(self) -> list[tuple[float, float]]:
        """This episode's crowd zones, (start, end) in metres along the rail."""
        return [(z.start, z.end) for z in self.world.zones]

    def people_positions(self) -> np.ndarray:
        """(N, 2) positions of every person, m (x along the rail, y across)."""
        return self.world.people_positions()

    def people_kinds(self) -> np.ndarray:
        """Per person: 0 = worker, 1 = visitor."""
        return self.world.kind.copy()

    def people_in_view(self) -> np.ndarray:
        """Indices of the people whose bounding square overlaps the current frame
        (`Camera.in_view`): everyone drawn in it, and a few beyond its corners."""
        return self.camera.in_view(self.world)

    def people_mask(self) -> np.ndarray:
        """Bool (H, W): pixels of the current frame covered by people."""
        return self.camera.people_mask(self.world)

    def person_masks(self) -> tuple[np.ndarray, np.ndarray]:
        """People in view and a bool (H, W) mask for each, for the current frame."""
        return self.camera.person_masks(self.world)

    def render_frame(self, exclude=()) -> np.ndarray:
        """The current frame re-rendered without the people in `exclude` (same world state)."""
        return self.camera.frame(self.world, exclude=exclude)


# --- the physical patrol: bounded acceleration -------------------------------------------
def accelerate(v: float, v_cmd: float, cfg: PatrolConfig) -> float:
    """The speed after one frame: v' = v + clip(v_cmd - v, -a_max/fps, +a_max/fps), m/s."""
    dv = cfg.a_max / cfg.fps
    return v + min(max(v_cmd - v, -dv), dv)


class PhysicalPatrolAisleEnv(PatrolAisleEnv):
    """The patrol with inertia: the action commands a speed that the robot approaches by at
    most `a_max / fps` per frame (`accelerate`). Everything else is v0's.

    - Episodes start at `v_min`. Eq. 2 scores the new speed v' on the frame it was chosen
      on; then the robot moves v'/fps. At the aisle's ends it turns back keeping |v'|.
    - Observation: `{"image": (n, n, 3) uint8 frame, "speed": (1,) float32 actual speed in
      m/s}`, the layout Stable-Baselines3's `MultiInputPolicy` takes.
    - `info` is v0's, with `speed` the actual speed (v_min at reset) and `commanded_speed`
      the speed the action asked for (v_min at reset, before any command).
    """

    def __init__(self, config: PatrolConfig | None = None, render_mode: str | None = None,
                 **overrides):
        super().__init__(config, render_mode, **overrides)
        n, c = self.cfg.frame_size, self.cfg
        self.observation_space = gym.spaces.Dict({
            "image": gym.spaces.Box(0, 255, (n, n, 3), np.uint8),
            "speed": gym.spaces.Box(c.v_min, c.v_max, (1,), np.float32)})

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        image, _ = super().reset(seed=seed, options=options)
        self.v = self.cfg.v_min
        return self._dict_obs(image), self._info_v1(self.v)

    def step(self, action):
        if self.world is None:
            raise RuntimeError("call reset() before step()")
        c = self.cfg
        v_cmd = action_to_speed(validate_action(action), c)
        self.v = accelerate(self.v, v_cmd, c)
        r = float(reward(self._e_f, self.v, c.e_d, c.fps, c.w_fov))  # E_f of the frame v' was chosen on
        self.world.step(self.v)
        self.t += 1
        obs = self._dict_obs(self._observe())
        return obs, r, False, self.t >= c.horizon, self._info_v1(v_cmd)

    def _dict_obs(self, image: np.ndarray) -> dict:
        return {"image": image, "speed": np.array([self.v], np.float32)}

    def _info_v1(self, v_cmd: float) -> dict:
        return {**self._info(speed=self.v), "commanded_speed": v_cmd}
