"""The allocator thresholds the Makefile exports change speed, never a number: a short training
run gives bit-identical weights with and without them (each in a fresh process, since glibc
reads them at start-up). ``python -m bench allocator`` measures the speed."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from patrolbook import ENV_ID, ENV_ID_V1

ALLOCATOR_ENV = {"MALLOC_MMAP_THRESHOLD_": "1073741824", "MALLOC_TRIM_THRESHOLD_": "4294967296"}

WEIGHTS_DIGEST = """
import hashlib, torch
from patrolbook.config import TrainConfig
from patrolbook.train import train
cfg = TrainConfig.for_env({env_id!r}, total_steps=240, learning_starts=64, batch_size=64,
                          val_episodes=0)
res = train(cfg, progress=False)
h = hashlib.sha256()
for _, v in sorted(res.ac.state_dict().items()):
    h.update(v.numpy().tobytes())
print(res.timing["updates"], h.hexdigest())
"""


def _start(env_id: str, allocator: bool) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k not in ALLOCATOR_ENV}
    if allocator:
        env |= ALLOCATOR_ENV
    return subprocess.Popen([sys.executable, "-c", WEIGHTS_DIGEST.format(env_id=env_id)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _digest(proc: subprocess.Popen) -> str:
    out, err = proc.communicate()
    assert proc.returncode == 0, err
    return out.strip().splitlines()[-1]


@pytest.mark.parametrize("env_id", [ENV_ID, ENV_ID_V1])
def test_allocator_thresholds_leave_the_weights_unchanged(env_id):
    # the two processes run side by side (one torch thread each): the test takes half the time
    plain, tuned = (_digest(p) for p in [_start(env_id, False), _start(env_id, True)])
    updates = int(plain.split()[0])
    assert updates > 40                      # enough updates for a difference to show
    assert tuned == plain


def test_makefile_exports_the_thresholds_it_is_tested_with():
    makefile = open(os.path.join(os.path.dirname(__file__), os.pardir, "Makefile")).read()
    for name, value in ALLOCATOR_ENV.items():
        assert f"export {name} := {value}\n" in makefile
