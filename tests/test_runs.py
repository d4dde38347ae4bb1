import ast
import re

import torch

from patrolbook import runs
from patrolbook.config import PatrolConfig
from patrolbook.train import TrainConfig

TINY = TrainConfig(total_steps=120, learning_starts=60, batch_size=8, val_every=0,
                   val_episodes=1)
TINY_ENV = PatrolConfig(horizon=40, frame_size=32)


def _patrolbook_imports(name: str) -> set[str]:
    tree = ast.parse((runs.PACKAGE_DIR / f"{name}.py").read_text())
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.level == 1:
                found.add(node.module.split(".")[0])
            elif node.module.startswith("patrolbook."):
                found.add(node.module.split(".")[1])
    return found


def _imported_from(root: str) -> set[str]:
    seen, todo = set(), [root]
    while todo:
        name = todo.pop()
        if name not in seen:
            seen.add(name)
            todo += sorted(_patrolbook_imports(name) - seen)
    return seen


def test_training_modules_cover_what_train_imports():
    seen = _imported_from("train")
    assert seen <= set(runs.TRAINING_MODULES), seen - set(runs.TRAINING_MODULES)


def test_baselines_cache_key_covers_what_the_baselines_import():
    from patrolbook import evaluate
    # compute_baselines is evaluate's; nets comes in through actor_policy only, which no
    # baseline runs, storage for writing the cache, checkpoint for evaluate's run loader
    seen = _imported_from("evaluate") - {"nets", "storage", "checkpoint"}
    assert seen <= set(evaluate.BASELINE_MODULES), seen - set(evaluate.BASELINE_MODULES)


def test_reference_cache_key_covers_what_the_references_import():
    from patrolbook import references
    seen = _imported_from("references") - {"storage", "checkpoint", "nets"}
    # storage is imported for writing the cache; checkpoint and nets come in through
    # evaluate's run loader and never run in a reference
    assert seen <= set(references.CODE_MODULES), seen - set(references.CODE_MODULES)


def test_key_depends_on_configs():
    k = runs.run_key(TINY, TINY_ENV)
    assert k == runs.run_key(TINY, TINY_ENV)
    assert k != runs.run_key(TINY.replace(seed=1), TINY_ENV)
    assert k != runs.run_key(TINY, TINY_ENV.replace(fps=5.0))


def test_second_call_loads_the_same_run_and_prints_the_same(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("PATROLBOOK_CACHE", str(tmp_path))
    first = runs.train_cached(TINY, TINY_ENV)
    out1, err1 = capfd.readouterr()
    second = runs.train_cached(TINY, TINY_ENV)
    out2, err2 = capfd.readouterr()
    assert first.trained and not second.trained and first.dir == second.dir
    for (k, a), b in zip(first.ac.state_dict().items(), second.ac.state_dict().values()):
        assert torch.equal(a, b), k
    assert repr(first.curve) == repr(second.curve) and len(first.curve) > 0  # nan-safe
    assert out1 == out2 == ""
    last_line = lambda err: err.replace("\r", "\n").strip().splitlines()[-1]
    assert "100%" in last_line(err1) and "100%" in last_line(err2)
    # the replayed bar ends with the same postfix (returns and losses) as the trained one
    postfix = lambda err: re.search(r"step/s, (.*)\]", last_line(err)).group(1)
    assert postfix(err1) == postfix(err2) and "val=" in postfix(err1)
    assert not list(tmp_path.glob("*.tmp*"))  # no half-written entries left behind


def test_train_many_trains_in_workers_what_train_cached_would(tmp_path, monkeypatch, capfd):
    monkeypatch.setenv("PATROLBOOK_CACHE", str(tmp_path))
    cfgs = [TINY.replace(seed=s) for s in (0, 1)]
    first = runs.train_many(cfgs, TINY_ENV, workers=2)
    assert [r.cfg.seed for r in first] == [0, 1] and not any(r.trained for r in first)
    assert capfd.readouterr().err == ""  # no progress bars, trained or cached
    # the same weights as a run trained here, in this process
    here = runs.train(cfgs[1], TINY_ENV, progress=False).ac
    for k, v in here.state_dict().items():
        assert torch.equal(v, first[1].ac.state_dict()[k]), k
    again = runs.train_many(cfgs, TINY_ENV)
    assert [r.dir for r in again] == [r.dir for r in first] and not any(r.trained for r in again)
