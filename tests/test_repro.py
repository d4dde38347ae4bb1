"""Tests for patrolbook.repro: seeding and the pinned CPU code path.

These tests check the environment that `make test` creates. Run outside make (plain
`pytest tests`) the pinning checks FAIL on purpose, with a message saying to run
`make test`: `make test` is the contract (README, .ci/run), and a silently skipped check
would hide a Makefile that stopped exporting the variables. The seeding tests pass
either way.
"""

from __future__ import annotations

import os
import re
import random
import warnings

import numpy as np
import pytest
import torch

from patrolbook import repro

RUN_VIA_MAKE = (
    "The CPU pinning environment is incomplete ({}). These checks test the environment "
    "that `make test` exports (see the Makefile); run them with `make test`."
)


@pytest.fixture
def restore_torch_state():
    det = torch.are_deterministic_algorithms_enabled()
    threads = torch.get_num_threads()
    rng = torch.get_rng_state()
    yield
    torch.use_deterministic_algorithms(det)
    torch.set_num_threads(threads)
    torch.set_rng_state(rng)


def _require_pinning_env():
    missing = repro.missing_pinning_env()
    if missing:
        pytest.fail(RUN_VIA_MAKE.format(", ".join(missing)), pytrace=False)


def test_pinning_env_is_exported():
    _require_pinning_env()


def test_torch_code_path_is_not_avx512():
    _require_pinning_env()
    path = repro.cpu_code_path()
    cap = path["torch_cpu_capability"]
    assert "AVX512" not in cap, f"ATEN_CPU_CAPABILITY=avx2 did not take effect: {cap}"
    if path["numpy_AVX2"]:
        # The CPU has AVX2, so the pin must select exactly AVX2 (not DEFAULT).
        assert cap == "AVX2", cap
    else:
        # Older CPU: ATen falls back to a lower path; still not AVX-512.
        assert cap in {"DEFAULT", "NO AVX"}, cap


def test_numpy_avx512_dispatch_disabled():
    _require_pinning_env()
    from numpy._core._multiarray_umath import __cpu_features__ as feats

    for name in ("X86_V4", "AVX512_ICL", "AVX512_SPR"):
        assert not feats.get(name, False), f"NPY_DISABLE_CPU_FEATURES did not disable {name}"
    assert repro.cpu_code_path()["numpy_X86_V4"] is False


def test_numpy_openblas_runs_the_pinned_kernels():
    _require_pinning_env()
    assert repro.cpu_code_path()["numpy_openblas_core"] == os.environ["OPENBLAS_CORETYPE"] == "Haswell"


def test_threads_follow_patrolbook_threads(restore_torch_state):
    _require_pinning_env()
    want = int(os.environ["PATROLBOOK_THREADS"])
    for var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS"):
        assert int(os.environ[var]) == want, f"{var}={os.environ[var]} != PATROLBOOK_THREADS={want}"
    repro.setup(seed=0)
    assert torch.get_num_threads() == want
    assert repro.cpu_code_path()["torch_threads"] == want


def test_setup_makes_draws_reproducible(restore_torch_state):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        g1 = repro.setup(seed=123)
        a = (torch.rand(5), g1.random(3), np.random.random(2), random.random())
        g2 = repro.setup(seed=123)
        b = (torch.rand(5), g2.random(3), np.random.random(2), random.random())
        g3 = repro.setup(seed=124)
        c = torch.rand(5)
    torch.testing.assert_close(a[0], b[0], rtol=0, atol=0)
    np.testing.assert_array_equal(a[1], b[1])
    np.testing.assert_array_equal(a[2], b[2])
    assert a[3] == b[3]
    assert not torch.equal(a[0], c)
    assert isinstance(g3, np.random.Generator)


def test_setup_enables_determinism_and_threads(restore_torch_state):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        repro.setup(seed=0, threads=1)
    assert torch.are_deterministic_algorithms_enabled()
    assert torch.get_num_threads() == 1


def test_setup_warns_without_pinning_env(monkeypatch, restore_torch_state):
    monkeypatch.delenv("ATEN_CPU_CAPABILITY", raising=False)
    with pytest.warns(RuntimeWarning, match="make lab"):
        repro.setup(seed=0)


def test_setup_rejects_bad_arguments(monkeypatch):
    with pytest.raises(ValueError):
        repro.setup(seed=-1)
    monkeypatch.setenv("PATROLBOOK_THREADS", "many")
    with pytest.raises(ValueError, match="PATROLBOOK_THREADS"):
        repro.setup(seed=0)


def test_report_prints_versions_and_code_path(capsys):
    repro.report()
    out = capsys.readouterr().out
    for key in ("python", "torch", "numpy", "gymnasium", "pymunk", "opencv", "matplotlib",
                "torch_cpu_capability", "numpy_X86_V4", "torch_threads"):
        assert key in out
    assert os.getcwd() not in out  # no absolute paths in notebook outputs


def _pretend_cpu(monkeypatch, machine="x86_64", vendor="AuthenticAMD", avx512=False):
    monkeypatch.setattr(repro.platform, "machine", lambda: machine)
    monkeypatch.setattr(repro, "_cpu_vendor", lambda: vendor)
    monkeypatch.setattr(repro, "_cpu_features", lambda: {"AVX2": True, "AVX512F": avx512})


@pytest.mark.parametrize("kind, why", [
    ({"vendor": "GenuineIntel"}, "this CPU's vendor is GenuineIntel, not AuthenticAMD"),
    ({"vendor": "GenuineIntel", "avx512": True}, "this CPU's vendor is GenuineIntel, not AuthenticAMD"),
    ({"machine": "aarch64"}, "this CPU's machine is aarch64, not x86-64"),
])
def test_setup_warns_on_a_cpu_unlike_the_outputs_one(monkeypatch, restore_torch_state, kind, why):
    _pretend_cpu(monkeypatch, **kind)
    assert repro.outputs_cpu_mismatch() == why
    with pytest.warns(RuntimeWarning, match=re.escape(why) + ".*can differ from the book"):
        repro.setup(seed=0)


@pytest.mark.parametrize("avx512", [False, True])
def test_setup_is_silent_about_the_cpu_on_the_outputs_kinds(monkeypatch, restore_torch_state, avx512):
    _pretend_cpu(monkeypatch, machine="AMD64", avx512=avx512)   # Windows' name for x86-64
    assert repro.cpu_kind() in repro.OUTPUTS_CPUS
    assert repro.outputs_cpu_mismatch() is None
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        repro.setup(seed=0)
    assert not [w for w in seen if "can differ from the book" in str(w.message)]


def test_this_cpu_kind_is_read_not_assumed():
    kind = repro.cpu_kind()
    assert all(set(kind) == set(k) for k in repro.OUTPUTS_CPUS)
    assert kind["vendor"] and isinstance(kind["AVX512F"], bool)


def test_a_combination_of_listed_values_that_is_not_listed_is_named(monkeypatch):
    monkeypatch.setattr(repro, "OUTPUTS_CPUS", ({"machine": "x86_64", "vendor": "AuthenticAMD", "AVX512F": False},
                                                {"machine": "x86_64", "vendor": "GenuineIntel", "AVX512F": True}))
    _pretend_cpu(monkeypatch, avx512=True)
    assert repro.outputs_cpu_mismatch() == ("this CPU (x86-64, AuthenticAMD, AVX-512) is not a "
                                            "listed combination")


def test_run_key_depends_on_the_kind_of_cpu(monkeypatch):
    from patrolbook import runs
    from patrolbook.config import PatrolConfig
    from patrolbook.train import TrainConfig
    _pretend_cpu(monkeypatch)
    amd = runs.run_key(TrainConfig(), PatrolConfig())
    _pretend_cpu(monkeypatch, vendor="GenuineIntel", avx512=True)
    assert runs.run_key(TrainConfig(), PatrolConfig()) != amd
    _pretend_cpu(monkeypatch, avx512=True)   # a kind the outputs reproduce on keeps its own runs
    assert runs.run_key(TrainConfig(), PatrolConfig()) != amd
