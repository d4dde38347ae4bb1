"""The run cache and the baselines cache never trust damaged files: real files are damaged
here, and the caches must notice, say so, and rebuild; no temporary folder survives."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import zipfile

import pytest
import torch

from patrolbook import runs
from patrolbook.config import PatrolConfig
from patrolbook.evaluate import baselines_for
from patrolbook.train import TrainConfig

TINY = TrainConfig(total_steps=120, learning_starts=60, batch_size=8, c1=4, c2=4, hidden=8,
                   val_every=0, val_episodes=1)
TINY_ENV = PatrolConfig(horizon=40, frame_size=32)


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("PATROLBOOK_CACHE", str(tmp_path))
    return tmp_path


def same_weights(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.ac.state_dict().values(),
                                                  b.ac.state_dict().values()))


def flip_bytes_in_a_tensor(path, n=64):
    with zipfile.ZipFile(path) as z:
        tensors = [i for i in z.infolist() if "/data/" in i.filename]
    member = max(tensors, key=lambda i: i.file_size)
    data = bytearray(path.read_bytes())
    h = member.header_offset  # local header: name and extra-field lengths at bytes 26..29
    start = h + 30 + int.from_bytes(data[h + 26:h + 28], "little") + int.from_bytes(
        data[h + 28:h + 30], "little")
    for i in range(start, start + min(n, member.file_size)):
        data[i] ^= 0x5A
    path.write_bytes(bytes(data))
    with pytest.raises(zipfile.BadZipFile):  # the bytes flipped are a tensor's: CRC-32 fails
        with zipfile.ZipFile(path) as z:
            z.read(member.filename)


def truncate(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 3])


def delete(path):
    path.unlink()


@pytest.mark.parametrize("damage, name, words", [
    (flip_bytes_in_a_tensor, "checkpoint.pt", "checkpoint.pt has changed"),
    (truncate, "checkpoint.pt", "checkpoint.pt has changed"),
    (delete, "checkpoint.pt", "checkpoint.pt: No such file"),  # curve.csv but no checkpoint
    (truncate, "curve.csv", "curve.csv has changed"),
    (delete, "digests.json", "no readable digests.json"),
])
def test_a_damaged_entry_is_moved_aside_and_rebuilt(cache, capfd, damage, name, words):
    first = runs.train_cached(TINY, TINY_ENV, progress=False)
    damage(first.dir / name)
    capfd.readouterr()
    second = runs.train_cached(TINY, TINY_ENV, progress=False)
    err = capfd.readouterr().err
    assert second.trained and second.dir == first.dir
    assert "is damaged" in err and words in err and "damaged1" in err
    assert same_weights(first, second)  # training is deterministic: the same run again
    assert (cache / f"{first.dir.name}.damaged1").is_dir()  # kept for inspection
    third = runs.train_cached(TINY, TINY_ENV, progress=False)
    assert not third.trained and same_weights(first, third)  # and the rebuilt entry is trusted
    assert capfd.readouterr().err == ""
    assert not list(cache.glob("*.tmp*"))


_SCRIPT = """
from patrolbook import runs
from patrolbook.config import PatrolConfig
from patrolbook.train import TrainConfig
runs.train_cached(TrainConfig(total_steps=20000, learning_starts=19990, c1=4, c2=4, hidden=8,
                              batch_size=8, val_every=200, val_episodes=1),
                  PatrolConfig(horizon=40, frame_size=32), progress=False)
"""


def _interrupted_training(cache, sig):
    p = subprocess.Popen([sys.executable, "-c", _SCRIPT], stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE,
                         env={**os.environ, "PATROLBOOK_CACHE": str(cache)})
    t0 = time.monotonic()
    while not list(cache.glob("*.tmp*/checkpoint.pt")):  # an entry is being written
        assert p.poll() is None, p.stderr.read()
        assert time.monotonic() - t0 < 300
        time.sleep(0.05)
    p.send_signal(sig)
    p.communicate(timeout=120)
    return p.returncode


def test_no_temporary_folder_survives_ctrl_c(cache):
    assert _interrupted_training(cache, signal.SIGINT) != 0
    assert list(cache.iterdir()) == []


def test_the_next_call_removes_what_a_sigkill_left(cache):
    assert _interrupted_training(cache, signal.SIGKILL) == -signal.SIGKILL
    stale = list(cache.glob("*.tmp*"))
    assert len(stale) == 1
    alive = cache / f"seed0-{'0' * 16}.tmp{os.getppid()}"  # a live process's: left alone
    alive.mkdir()
    runs.train_cached(TINY, TINY_ENV, progress=False)
    assert not stale[0].exists() and alive.is_dir()


# --- the baselines cache ------------------------------------------------------------------
SEEDS = [100_000]


@pytest.fixture(scope="module")
def baselines():
    return baselines_for(TINY_ENV, SEEDS)  # no cache


@pytest.mark.parametrize("content", ['{"key": 1}', "[1, 2]", "not json", "",
                                     '[{"key": {}, "value": {"oracle": "x"}}]',
                                     '[{"key": {}}]'])
def test_an_invalid_baselines_cache_is_reported_and_rebuilt(tmp_path, capsys, baselines, content):
    path = tmp_path / "baselines.json"
    path.write_text(content)
    assert baselines_for(TINY_ENV, SEEDS, cache=path) == baselines
    assert f"baselines cache {path} is invalid" in capsys.readouterr().err
    entries = json.loads(path.read_text())  # rebuilt: one valid entry
    assert [e["value"] for e in entries] == [baselines]
    assert baselines_for(TINY_ENV, SEEDS, cache=path) == baselines
    assert capsys.readouterr().err == ""


def test_the_baselines_cache_misses_when_their_code_changes(tmp_path, monkeypatch, baselines):
    from patrolbook import evaluate
    path = tmp_path / "baselines.json"
    evaluate.write_baselines(path, TINY_ENV, SEEDS, baselines)
    assert evaluate.read_baselines(path, TINY_ENV, SEEDS) == baselines
    real = evaluate.source_digest
    assert real(evaluate.BASELINE_MODULES) == evaluate.cache_key(TINY_ENV, SEEDS)["code"]
    monkeypatch.setattr(evaluate, "source_digest", lambda names: "edited" + real(names)[6:])
    assert evaluate.read_baselines(path, TINY_ENV, SEEDS) is None
