"""Training loop, checkpoints, evaluation protocol and CLI (small, fast configurations)."""

from __future__ import annotations


import pytest
import torch

from patrolbook.config import PatrolConfig
from patrolbook.evaluate import check_eval_seeds, eval_seeds, normalized_score
from patrolbook.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from patrolbook.train import TrainConfig, build_actor_critic, check_run_length, train

TINY = dict(total_steps=300, learning_starts=64, batch_size=16, c1=8, c2=8, hidden=16,
            val_every=0, val_episodes=0, buffer_capacity=1000)


@pytest.fixture(scope="module")
def tiny_runs(tmp_path_factory):
    cfg = TrainConfig(seed=3, **TINY)
    out = tmp_path_factory.mktemp("run")
    a = train(cfg, out_dir=out, progress=False)
    b = train(cfg, progress=False)
    return cfg, out, a, b


def test_trainconfig_validation_names_the_field():
    for field, bad in [("batch_size", 0), ("gamma", 1.5), ("noise", "pink"), ("lr_actor", 0.0),
                       ("deploy", "best"), ("lr_final_fraction", 2.0),
                       ("seed", 90), ("total_steps", 2.5), ("shared_encoder", 1)]:
        with pytest.raises(ValueError, match=field):
            TrainConfig(**{field: bad})
    with pytest.raises(ValueError, match="learning_starts"):
        TrainConfig(total_steps=100, learning_starts=100)
    cfg = TrainConfig()
    assert TrainConfig.from_dict(cfg.to_dict()) == cfg
    with pytest.raises(ValueError, match="unknown"):
        TrainConfig.from_dict({**cfg.to_dict(), "bogus": 1})


def test_same_seed_bit_identical_weights_and_changed_from_init(tiny_runs):
    cfg, _, a, b = tiny_runs
    assert a.timing["updates"] >= 200
    torch.manual_seed(cfg.seed)
    init = build_actor_critic(cfg).state_dict()
    sa, sb = a.ac.state_dict(), b.ac.state_dict()
    assert sa.keys() == sb.keys() == init.keys()
    for k in sa:
        assert torch.equal(sa[k], sb[k]), k
    changed = [k for k in sa if not torch.equal(sa[k], init[k])]
    assert len(changed) == len(sa), f"unchanged: {set(sa) - set(changed)}"
    assert a.curve == b.curve


def test_checkpoint_roundtrip_and_curve(tiny_runs):
    cfg, out, a, _ = tiny_runs
    assert sorted(p.name for p in out.iterdir()) == ["checkpoint.pt", "curve.csv"]  # no temp files
    ac, cfg2, env_cfg, step = load_checkpoint(out)
    assert cfg2 == cfg and env_cfg == PatrolConfig() and step == cfg.total_steps
    for k, v in a.ac.state_dict().items():
        assert torch.equal(ac.state_dict()[k], v)
    x = torch.randint(0, 256, (2, 64, 64, 3), dtype=torch.uint8)
    with torch.no_grad():
        torch.testing.assert_close(ac.actor(x), a.ac.actor(x))
    targ, *_ = load_checkpoint(out, which="target")
    online, *_ = load_checkpoint(out, which="online")
    deployed, other = (targ, online) if cfg.deploy == "target" else (online, targ)
    assert all(torch.equal(deployed.state_dict()[k], v) for k, v in ac.state_dict().items())
    assert not all(torch.equal(other.state_dict()[k], v) for k, v in ac.state_dict().items())
    with pytest.raises(ValueError):
        load_checkpoint(out, which="best")
    lines = (out / "curve.csv").read_text().splitlines()
    assert lines[0] == "step,episode,kind,ret,loss_q,loss_pi"
    assert len(lines) == 1 + len(a.curve)


def test_checkpoint_errors(tiny_runs, tmp_path):
    cfg, out, a, _ = tiny_runs
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    with pytest.raises(CheckpointError, match="not a patrolbook checkpoint"):
        load_checkpoint(junk)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(2)}, other)
    with pytest.raises(CheckpointError, match="not a patrolbook checkpoint"):
        load_checkpoint(other)
    with pytest.raises(CheckpointError, match="no checkpoint"):
        load_checkpoint(tmp_path / "missing")
    with pytest.raises(CheckpointError, match="TrainConfig mismatch: .*batch_size"):
        load_checkpoint(out, expect_train_config=cfg.replace(batch_size=32))
    with pytest.raises(CheckpointError, match="PatrolConfig mismatch: .*e_d"):
        load_checkpoint(out, expect_env_config=PatrolConfig(e_d=0.02))
    # weights that do not fit the stored config
    path = save_checkpoint(tmp_path / "c.pt", a.ac, cfg.replace(c1=4), PatrolConfig(), step=1)
    with pytest.raises(CheckpointError, match="do not fit"):
        load_checkpoint(path)


def test_gamma_positive_bootstraps_and_moves_targets():
    """The same seed at gamma = 0 and 0.9: identical until the first update, so any
    difference in the weights comes from the backup's gamma Q_targ term. (That truncated
    transitions bootstrap is pinned in test_train_rules.py.)"""
    cfg = TrainConfig(seed=1, **{**TINY, "total_steps": 120, "deploy": "online"})
    runs = {g: train(cfg.replace(gamma=g), progress=False) for g in (0.0, 0.9)}
    assert runs[0.9].timing["updates"] == 120 - 64
    a, b = (runs[g].ac.critic.state_dict() for g in (0.0, 0.9))
    assert any(not torch.equal(a[k], b[k]) for k in a)
    torch.manual_seed(cfg.seed)
    init = build_actor_critic(cfg).state_dict()
    targ = train(cfg.replace(gamma=0.9, deploy="target"), progress=False).ac
    moved = [k for k, v in targ.state_dict().items() if not torch.equal(v, init[k])]
    assert len(moved) == len(init)                       # every target tensor moved
    assert all(torch.isfinite(p).all() for p in targ.parameters())


def test_eval_seed_rules_and_normalized_score():
    assert eval_seeds(3) == [100_000, 100_001, 100_002]
    with pytest.raises(ValueError, match="100,000"):
        check_eval_seeds([99_999, 100_000])
    with pytest.raises(ValueError, match="100,000"):
        eval_seeds(2, seed=5)
    assert normalized_score(-1.0, -2.0, 0.0) == pytest.approx(0.5)
    assert normalized_score(-2.0, -2.0, 0.0) == 0.0
    with pytest.raises(ValueError):
        normalized_score(-1.0, 0.0, -2.0)


def test_a_run_keeps_to_the_patrols_of_its_seed(tmp_path):
    from patrolbook.seeds import TUNING_SEEDS, train_seed
    env_cfg = PatrolConfig(horizon=20)
    with pytest.raises(ValueError, match="20001 needs more than the 1000 patrols"):
        train(TrainConfig(seed=89, **{**TINY, "total_steps": 20_001}), env_cfg,
              out_dir=tmp_path / "run", progress=False)
    assert not (tmp_path / "run").exists()                      # refused before any work
    check_run_length(TrainConfig(seed=89, **{**TINY, "total_steps": 20_000}), env_cfg)  # 1000: all
    assert train_seed(89, 999) < TUNING_SEEDS[0]
    with pytest.raises(ValueError, match="at most 1000 episodes"):
        train_seed(89, 1000)


def test_cli_usage_errors_exit_nonzero_without_traceback(capsys):
    from patrolbook.__main__ import main
    for argv in ([], ["train"], ["train", "--seed", "x", "--out", "d"],
                 ["evaluate", "d", "--episodes", "0"], ["fly"]):
        with pytest.raises(SystemExit) as e:
            main(argv)
        assert e.value.code == 2
        err = capsys.readouterr().err
        assert "usage:" in err and "Traceback" not in err


def test_cli_evaluate_refuses_low_seeds_and_bad_dir(tmp_path, capsys):
    from patrolbook.__main__ import main
    with pytest.raises(SystemExit) as e:
        main(["evaluate", str(tmp_path), "--seed", "5"])
    assert "100,000" in str(e.value.code)
    with pytest.raises(SystemExit) as e:
        main(["evaluate", str(tmp_path)])
    assert "no checkpoint" in str(e.value.code)


def test_cli_plugin_hook(monkeypatch):
    import sys
    import types

    import patrolbook.__main__ as cli
    mod = types.ModuleType("fake_plugin")

    def register_cli(sub):
        p = sub.add_parser("hello")
        p.set_defaults(func=lambda args: 7)
    mod.register_cli = register_cli
    monkeypatch.setitem(sys.modules, "fake_plugin", mod)
    monkeypatch.setattr(cli, "PLUGIN_MODULES", ("fake_plugin", "no_such_module_xyz"))
    assert cli.main(["hello"]) == 7


def test_cli_evaluate_prints_one_json_object(tiny_runs, tmp_path, capsys):
    """End to end on one episode, with the baselines taken from a prepared cache (the
    real grid search costs 180 episodes)."""
    import json

    from patrolbook.__main__ import main
    from patrolbook.evaluate import cache_key
    _, out, _, _ = tiny_runs
    key = cache_key(PatrolConfig(), [100_000])
    value = {"oracle": -0.1, "const": -4.0, "const_speed": 0.45, "random": -9.0}
    cache = tmp_path / "baselines.json"
    cache.write_text(json.dumps([{"key": key, "value": value}]))
    capsys.readouterr()
    assert main(["evaluate", str(out), "--episodes", "1", "--baselines-cache", str(cache)]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 1
    res = json.loads(lines[0])
    assert res["episodes"] == 1 and res["oracle"] == -0.1 and res["best_constant"] == -4.0
    assert res["normalized_score"] == pytest.approx((res["agent"] + 4.0) / 3.9)
