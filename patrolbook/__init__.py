"""patrolbook: the library behind the book.

Importing it registers the two patrols with gymnasium, by name only: the modules load on
first use, so ``import patrolbook.reward`` needs gymnasium, numpy and OpenCV, not torch or pymunk.
"""

import importlib
import warnings

import gymnasium as gym

ENV_ID = "patrolbook/PatrolAisle-v0"
"""The memoryless patrol: the speed follows the command at once."""
ENV_ID_V1 = "patrolbook/PatrolAisle-v1"
"""The physical patrol: bounded acceleration, the robot's speed in the observation."""

__all__ = ["ENV_ID", "ENV_ID_V1", "PatrolAisleEnv", "PhysicalPatrolAisleEnv", "PatrolConfig"]
__version__ = "0.1.0"

# no max_episode_steps: the envs truncate themselves at cfg.horizon
for _id, _cls in ((ENV_ID, "PatrolAisleEnv"), (ENV_ID_V1, "PhysicalPatrolAisleEnv")):
    if _id not in gym.registry:
        gym.register(id=_id, entry_point=f"patrolbook.env:{_cls}", disable_env_checker=False,
                     order_enforce=True)
# v1 is the physical patrol, not a newer release of v0: both stay in use, so gymnasium's
# "v0 is out of date" deprecation warning for our own id is noise.
warnings.filterwarnings("ignore", message=r".*patrolbook/PatrolAisle-v0 is out of date",
                        category=DeprecationWarning)

_LAZY = {"PatrolConfig": "config", "PatrolAisleEnv": "env", "PhysicalPatrolAisleEnv": "env"}


def __getattr__(name: str):
    """`patrolbook.repro`, `patrolbook.PatrolConfig`, ...: imported when first used."""
    if name in _LAZY:
        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    try:
        return importlib.import_module(f".{name}", __name__)
    except ModuleNotFoundError as e:
        if e.name != f"{__name__}.{name}":
            raise
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}") from None
