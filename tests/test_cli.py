"""The command line as a user meets it: the real ``python -m patrolbook`` in a subprocess,
interrupted by real signals. Nothing a user does loses a finished run, and every error is
one line on stderr."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import torch

from patrolbook.config import PatrolConfig
from patrolbook.evaluate import cache_key
from patrolbook.checkpoint import load_checkpoint, save_checkpoint
from patrolbook.train import TrainConfig, build_actor_critic

NETS = ["--set", "c1=4", "--set", "c2=4", "--set", "hidden=8", "--set", "batch_size=8"]
QUICK = ["--total-steps", "40", "--set", "learning_starts=20", "--set", "val_episodes=0",
         *NETS, "--no-progress"]
# long enough to be interrupted: no updates, a checkpoint with every validation
def long(val_episodes: int = 1) -> list[str]:
    return ["--total-steps", "20000", "--set", "learning_starts=19990", "--set", "val_every=300",
            "--set", f"val_episodes={val_episodes}", *NETS]


LONG = long()
TINY_ENV = PatrolConfig(horizon=40, frame_size=32)
NAN_AT = "actor.head.2.weight"


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "patrolbook", *map(str, args)],
                          capture_output=True, text=True, timeout=600)


def one_line(stderr: str) -> str:
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr
    assert "Traceback" not in stderr
    return lines[0]


class Running:
    """`python -m patrolbook ARGS` in the background, its stderr collected as it comes."""

    def __init__(self, *args):
        self.p = subprocess.Popen([sys.executable, "-m", "patrolbook", *map(str, args)],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        self.err = ""
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    def _read(self):
        for chunk in iter(lambda: self.p.stderr.read(1), ""):
            self.err += chunk

    def wait_for(self, condition, timeout=300.0):
        t0 = time.monotonic()
        while not condition():
            assert self.p.poll() is None, f"exited early ({self.p.returncode}): {self.err}"
            assert time.monotonic() - t0 < timeout, "timed out"
            time.sleep(0.05)

    def stop(self, sig) -> tuple[int, str, str]:
        self.p.send_signal(sig)
        out = self.p.stdout.read()
        rc = self.p.wait(timeout=120)
        self._reader.join(timeout=10)
        return rc, out, self.err


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("finished")
    r = cli("train", "--seed", 0, "--out", d, *QUICK)
    assert r.returncode == 0, r.stderr
    return d


def copy_run(src: Path, dst: Path) -> Path:
    dst.mkdir()
    for name in ("checkpoint.pt", "curve.csv"):
        (dst / name).write_bytes((src / name).read_bytes())
    (dst / "notes.txt").write_text("mine")  # a user's file: never touched
    (dst / "baselines.json").write_text("[]")  # evaluate's cache: not part of the run
    return dst


def tiny_checkpoint(d: Path, step: int | None = None, nan: bool = False) -> Path:
    cfg = TrainConfig(total_steps=40, learning_starts=20, c1=4, c2=4, hidden=8)
    torch.manual_seed(0)
    ac = build_actor_critic(cfg)
    if nan:
        with torch.no_grad():
            ac.state_dict()[NAN_AT].view(-1)[0] = float("nan")
    d.mkdir(parents=True, exist_ok=True)
    save_checkpoint(d / "checkpoint.pt", ac, cfg, TINY_ENV,
                    step=cfg.total_steps if step is None else step)
    return d


def fake_baselines(path: Path, env_cfg: PatrolConfig) -> Path:
    key = cache_key(env_cfg, [100_000])
    value = {"oracle": -0.1, "const": -4.0, "const_speed": 0.45, "random": -9.0}
    path.write_text(json.dumps([{"key": key, "value": value}]))
    return path


# --- a run in --out is never lost -------------------------------------------------------
def test_train_refuses_a_dir_holding_a_run(finished_run, tmp_path):
    d = copy_run(finished_run, tmp_path / "run")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    r = cli("train", "--seed", 1, "--out", d, *QUICK)
    assert r.returncode == 1 and r.stdout == ""
    line = one_line(r.stderr)
    assert "already holds a run" in line and "--overwrite" in line
    assert {p.name: p.read_bytes() for p in d.iterdir()} == before


def test_overwrite_swaps_in_the_new_run_and_leaves_other_files(finished_run, tmp_path):
    d = copy_run(finished_run, tmp_path / "run")
    r = cli("train", "--seed", 1, "--out", d, "--overwrite", *QUICK)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["seed"] == 1
    assert load_checkpoint(d)[1].seed == 1
    assert sorted(p.name for p in d.iterdir()) == ["baselines.json", "checkpoint.pt",
                                                   "curve.csv", "notes.txt"]
    assert (d / "notes.txt").read_text() == "mine" and (d / "baselines.json").read_text() == "[]"


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGKILL])
def test_interrupted_replacement_keeps_the_finished_run(finished_run, tmp_path, sig):
    d = copy_run(finished_run, tmp_path / "run")
    before = {p.name: p.read_bytes() for p in d.iterdir()}
    run = Running("train", "--seed", 2, "--out", d, "--overwrite", *LONG, "--no-progress")
    run.wait_for(lambda: any(d.glob(".staging-*/checkpoint.pt")))  # the new run is half-way
    rc, out, err = run.stop(sig)
    after = {p.name: p.read_bytes() for p in d.iterdir() if not p.name.startswith(".staging")}
    assert after == before
    if sig == signal.SIGINT:
        assert rc == 130 and out == ""
        assert "still holds the previous run" in one_line(err)
        assert not list(d.glob(".staging-*"))
    else:  # nothing runs on SIGKILL: the next train cleans the staging folder up
        assert list(d.glob(".staging-*"))
        r = cli("train", "--seed", 1, "--out", d, "--overwrite", *QUICK)
        assert r.returncode == 0, r.stderr
        assert not list(d.glob(".staging-*")) and load_checkpoint(d)[1].seed == 1


def test_ctrl_c_keeps_the_last_checkpoint_and_scoring_says_unfinished(tmp_path):
    d = tmp_path / "run"
    run = Running("train", "--seed", 0, "--out", d, *LONG, "--no-progress")
    run.wait_for(lambda: (d / "checkpoint.pt").exists())
    rc, out, err = run.stop(signal.SIGINT)
    assert rc == 130 and out == ""
    _, cfg, env_cfg, step = load_checkpoint(d)
    assert 300 <= step < cfg.total_steps == 20_000
    assert f"kept the checkpoint at step {step:,} of 20,000" in one_line(err)

    cache = fake_baselines(tmp_path / "b.json", env_cfg)
    r = cli("evaluate", d, "--episodes", 1, "--baselines-cache", cache)
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    assert res["finished"] is False and res["step"] == step
    assert "unfinished run" in one_line(r.stderr) and f"step {step:,} of 20,000" in r.stderr


# torch imports parts of itself lazily in the first second of a run; a Ctrl-C at any moment
# of it must still end in the one line
@pytest.mark.parametrize("delay", [0.0, 0.3, 1.0])
def test_ctrl_c_before_the_first_checkpoint_says_nothing_was_kept(tmp_path, delay):
    d = tmp_path / "run"
    run = Running("train", "--seed", 0, "--out", d, *long(val_episodes=0))
    run.wait_for(lambda: "train:" in run.err)  # the progress bar: training has started
    time.sleep(delay)
    rc, out, err = run.stop(signal.SIGINT)
    assert rc == 130 and out == "" and "Traceback" not in err
    assert err.strip().splitlines()[-1] == ("patrolbook train: interrupted; nothing was kept "
                                            "(no checkpoint had been written yet)")
    assert not (d / "checkpoint.pt").exists()


def test_explain_says_a_run_is_unfinished(tmp_path):
    d = tiny_checkpoint(tmp_path / "run", step=20)
    r = cli("explain", d, "--episodes", 1)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["finished"] is False
    assert "unfinished run" in one_line(r.stderr) and "step 20 of 40" in r.stderr


# --- output paths are checked before the work, errors are one line ----------------------
def test_output_paths_are_checked_before_any_work(tmp_path):
    a_file = tmp_path / "a_file"
    a_file.write_text("x")
    d = tiny_checkpoint(tmp_path / "run")
    for args, words in [(("train", "--seed", 0, "--out", a_file, *QUICK), "is a file"),
                        (("evaluate", d, "--baselines-cache", tmp_path / "missing" / "b.json"),
                         "does not exist"),
                        (("explain", d, "--figures", a_file), "is a file")]:
        r = cli(*args)
        assert r.returncode == 1 and r.stdout == "", r.stderr
        assert words in one_line(r.stderr), r.stderr
    assert a_file.read_text() == "x"


@pytest.mark.parametrize("damage, words", [("nan", "non-finite"), ("truncate", "truncated")])
def test_damaged_checkpoints_are_refused_saying_why(tmp_path, damage, words):
    d = tiny_checkpoint(tmp_path / "run", nan=damage == "nan")
    if damage == "truncate":
        data = (d / "checkpoint.pt").read_bytes()
        (d / "checkpoint.pt").write_bytes(data[: len(data) // 2])
    r = cli("evaluate", d, "--episodes", 1, "--baselines-cache", tmp_path / "b.json")
    assert r.returncode == 1 and r.stdout == ""
    line = one_line(r.stderr)
    assert words in line and "RuntimeError" not in line
    if damage == "nan":
        assert f"'{NAN_AT}'" in line


def test_an_option_given_twice_is_refused(tmp_path):
    r = cli("train", "--seed", 0, "--set", "seed=3", "--out", tmp_path / "run", *QUICK)
    assert r.returncode == 1 and "seed is set twice" in one_line(r.stderr)
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("argv, words", [
    (["--total-steps", "50", "--set", "total_steps=60"], "total_steps is set twice"),
    (["--set", "gamma=0.5", "--set", "gamma=0.6"], "--set gamma=... is given twice"),
    (["--set", "bogus=1"], "unknown TrainConfig fields: ['bogus']"),
    (["--set", "gamma=true"], "TrainConfig.gamma must be a real number"),
    (["--set", "hidden=8.0"], "TrainConfig.hidden must be an integer"),
    (["--set", "layer_norm=1"], "TrainConfig.layer_norm must be True or False"),
    (["--total-steps", "700001"], "needs more than the 1000 patrols a run seed owns"),
])
def test_bad_train_options_name_the_field(tmp_path, argv, words):
    from patrolbook.__main__ import main
    with pytest.raises(SystemExit) as e:
        main(["train", "--seed", "0", "--out", str(tmp_path / "run"), *argv])
    assert words in str(e.value.code) and str(e.value.code).startswith("patrolbook train: error:")
    assert not (tmp_path / "run").exists()


def test_evaluate_prints_the_result_before_writing_its_cache(tmp_path, capsys, monkeypatch):
    from patrolbook import evaluate
    from patrolbook.__main__ import main

    def full_disk(*args):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(evaluate, "write_baselines", full_disk)
    d = tiny_checkpoint(tmp_path / "run")
    assert main(["evaluate", str(d), "--episodes", "1"]) == 1
    out, err = capsys.readouterr()
    assert json.loads(out)["finished"] is True  # the result is out, and whole
    assert one_line(err) == "patrolbook evaluate: error: [Errno 28] No space left on device"
