"""patrolbook: the library behind the book. Importing it registers the environments."""

import warnings

import gymnasium as gym

from . import repro  # noqa: F401  (seeding and the CPU code path, used by every chapter)
from .config import PatrolConfig
from .env import ENV_ID, ENV_ID_V1, PatrolAisleEnv, PhysicalPatrolAisleEnv

__all__ = ["ENV_ID", "ENV_ID_V1", "PatrolAisleEnv", "PhysicalPatrolAisleEnv", "PatrolConfig"]
__version__ = "0.1.0"

if ENV_ID not in gym.registry:
    # no max_episode_steps: the env truncates itself at cfg.horizon
    gym.register(id=ENV_ID, entry_point="patrolbook.env:PatrolAisleEnv",
                 disable_env_checker=False, order_enforce=True)
# v1 is the physical patrol, not a newer release of v0: both stay in use, so gymnasium's
# "v0 is out of date" deprecation warning for our own id is noise.
warnings.filterwarnings("ignore", message=r".*patrolbook/PatrolAisle-v0 is out of date",
                        category=DeprecationWarning)
if ENV_ID_V1 not in gym.registry:
    gym.register(id=ENV_ID_V1, entry_point="patrolbook.env:PhysicalPatrolAisleEnv",
                 disable_env_checker=False, order_enforce=True)
