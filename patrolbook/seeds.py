"""Every seed range of the project, in one place. The ranges are disjoint, so no patrol
that scores an agent was ever trained, tuned or validated on:

- training: run seed s (0..MAX_TRAIN_SEED) plays episodes s*1000, s*1000 + 1, ..., at
  most EPISODES_PER_TRAIN_SEED of them (`train_seed` refuses more);
- tuning (the best constant speed, the causal reference's cap): TUNING_SEEDS;
- validation during training: VAL_SEED0, VAL_SEED0 + 1, ...;
- evaluation: EVAL_SEED0, EVAL_SEED0 + 1, ...
"""

from __future__ import annotations

EPISODES_PER_TRAIN_SEED = 1000
MAX_TRAIN_SEED = 89
"""Training episode seeds s*1000 + k stay below TUNING_SEEDS."""
TUNING_SEEDS = tuple(range(90_000, 90_005))
VAL_SEED0 = 95_000
EVAL_SEED0 = 100_000


def train_seed(seed: int, episode: int) -> int:
    """The env seed of training episode `episode` (0, 1, ...) of run seed `seed`."""
    if not 0 <= episode < EPISODES_PER_TRAIN_SEED:
        raise ValueError(f"a training run plays at most {EPISODES_PER_TRAIN_SEED} episodes "
                         f"(more would reuse the next run seed's patrols); episode {episode}")
    return seed * EPISODES_PER_TRAIN_SEED + episode


def validation_seeds(episodes: int) -> list[int]:
    return [VAL_SEED0 + i for i in range(episodes)]


def check_tuning_seeds(seeds) -> None:
    if any(s >= EVAL_SEED0 for s in seeds):
        raise ValueError(f"tuning seeds must be below {EVAL_SEED0:,}: evaluation seeds stay "
                         f"unseen")


def check_eval_seeds(seeds) -> list[int]:
    seeds = [int(s) for s in seeds]
    low = [s for s in seeds if s < EVAL_SEED0]
    if low:
        raise ValueError(f"evaluation seeds must be >= {EVAL_SEED0:,} (seeds below are used "
                         f"for training, tuning and validation); got {low}")
    if not seeds:
        raise ValueError("need at least one evaluation seed")
    return seeds


def eval_seeds(episodes: int, seed: int = EVAL_SEED0) -> list[int]:
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    return check_eval_seeds(range(seed, seed + episodes))
