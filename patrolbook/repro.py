"""Reproducibility: seeding, thread counts and the CPU code path.

Every chapter starts with ``patrolbook.repro.setup(seed=...)`` and ends with
``patrolbook.repro.report()``.

Bit-for-bit reproducibility across machines needs more than seeds. torch (ATen, oneDNN)
and numpy choose SIMD kernels by CPU (AVX2 or AVX-512), and last-bit differences grow
through thousands of SGD steps into different printed numbers. The Makefile therefore
exports, *before* torch or numpy is imported::

    ATEN_CPU_CAPABILITY=avx2  ONEDNN_MAX_CPU_ISA=AVX2
    NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"
    OPENBLAS_CORETYPE=Haswell  OPENBLAS_L2_SIZE=512
    OMP_NUM_THREADS=MKL_NUM_THREADS=OPENBLAS_NUM_THREADS=PATROLBOOK_THREADS=<n>
    PYTHONHASHSEED=0

These variables only work if they are set before the process starts, so this module can
check them but cannot set them. :func:`setup` warns when they are missing (for example,
a notebook opened outside ``make lab``). They fix the instruction set and numpy's OpenBLAS
kernels, not the kernels MKL (torch) picks by CPU model, so the promise is bit-for-bit on the
kind of CPU the outputs were computed on and on those checked since (:data:`OUTPUTS_CPUS`);
:func:`setup` warns on any other.
"""

from __future__ import annotations

import os
import platform
import random
import warnings
from importlib import metadata

import numpy as np
import torch

__all__ = ["PINNING_ENV", "setup", "cpu_code_path", "report", "missing_pinning_env",
           "outputs_cpu_mismatch", "cpu_kind", "openblas_core", "OUTPUTS_CPUS"]

#: Environment variables the Makefile exports, with the value each one must have.
#: ``None`` means "must be set, any value" (thread counts may be tuned in the Makefile).
PINNING_ENV: dict[str, str | None] = {
    "ATEN_CPU_CAPABILITY": "avx2",
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "NPY_DISABLE_CPU_FEATURES": "X86_V4 AVX512_ICL AVX512_SPR",
    "OPENBLAS_CORETYPE": "Haswell",
    "OPENBLAS_L2_SIZE": "512",
    "OMP_NUM_THREADS": None,
    "MKL_NUM_THREADS": None,
    "OPENBLAS_NUM_THREADS": None,
    "PATROLBOOK_THREADS": None,
    "PYTHONHASHSEED": "0",
}

_DEFAULT_THREADS = 2


def missing_pinning_env() -> list[str]:
    """Names of pinning variables that are unset or differ from :data:`PINNING_ENV`."""
    bad = []
    for name, want in PINNING_ENV.items():
        have = os.environ.get(name)
        if have is None or (want is not None and have.split() != want.split()):
            bad.append(name)
    return bad


def _default_threads() -> int:
    raw = os.environ.get("PATROLBOOK_THREADS", str(_DEFAULT_THREADS))
    try:
        n = int(raw)
    except ValueError:
        raise ValueError(f"PATROLBOOK_THREADS must be a positive integer, got {raw!r}") from None
    if n < 1:
        raise ValueError(f"PATROLBOOK_THREADS must be a positive integer, got {n}")
    return n


#: The kinds of CPU on which the committed outputs reproduce bit for bit under the pins: the
#: first is the one they were computed on, the second one where strict nbval reproduced every
#: chapter. The kind decides which SIMD and BLAS kernels run, and so the last bits of every result.
OUTPUTS_CPUS: tuple[dict, ...] = (
    {"machine": "x86_64", "vendor": "AuthenticAMD", "AVX512F": False},
    {"machine": "x86_64", "vendor": "AuthenticAMD", "AVX512F": True},
)
_FIELD_NAMES = {"machine": lambda v: "x86-64" if v == "x86_64" else v,
                "vendor": str, "AVX512F": lambda v: "AVX-512" if v else "no AVX-512"}


def cpu_kind() -> dict:
    """This CPU's machine, vendor and AVX-512 flag, keyed as the entries of :data:`OUTPUTS_CPUS`."""
    machine = platform.machine().lower()
    return {"machine": "x86_64" if machine == "amd64" else machine,
            "vendor": _cpu_vendor(),
            "AVX512F": bool(_cpu_features().get("AVX512F", False))}


def outputs_cpu_mismatch() -> str | None:
    """Why this CPU is not of a kind the committed outputs reproduce on
    (:data:`OUTPUTS_CPUS`), or None if it is."""
    kind = cpu_kind()
    if kind in OUTPUTS_CPUS:
        return None
    for field, name in _FIELD_NAMES.items():  # the first field no listed kind shares
        known = sorted({k[field] for k in OUTPUTS_CPUS})
        if kind[field] not in known:
            return (f"this CPU's {field} is {name(kind[field])}, not "
                    + " or ".join(name(v) for v in known))
    return ("this CPU (" + ", ".join(n(kind[f]) for f, n in _FIELD_NAMES.items())
            + ") is not a listed combination")


def _cpu_vendor() -> str:
    try:  # Linux; the Makefile's CPU pins are for Linux x86-64
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("vendor_id"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def openblas_core() -> str:
    """The kernel family numpy's bundled OpenBLAS runs (``OPENBLAS_CORETYPE`` picks it), or
    "unknown" where numpy is not linked to a bundled OpenBLAS."""
    import ctypes
    import glob
    libs = glob.glob(os.path.join(os.path.dirname(np.__file__), os.pardir, "numpy.libs",
                                  "libscipy_openblas*"))
    try:
        get = ctypes.CDLL(libs[0]).scipy_openblas_get_corename64_
    except (IndexError, OSError, AttributeError):
        return "unknown"
    get.restype = ctypes.c_char_p
    return get().decode()


def _cpu_features() -> dict:
    try:
        from numpy._core._multiarray_umath import __cpu_features__
    except ImportError:  # numpy < 2
        from numpy.core._multiarray_umath import __cpu_features__
    return __cpu_features__


def setup(seed: int, threads: int | None = None) -> np.random.Generator:
    """Seed Python, numpy and torch; fix torch's thread counts; make torch deterministic.

    Parameters
    ----------
    seed:
        Seed for ``random``, numpy's global state, the returned generator and torch.
    threads:
        Intra-op threads for torch. Default: ``$PATROLBOOK_THREADS`` or 2.

    Returns
    -------
    numpy.random.Generator
        ``np.random.default_rng(seed)``: pass it on instead of using global state.
    """
    seed = int(seed)
    if seed < 0:
        raise ValueError(f"seed must be non-negative, got {seed}")

    missing = missing_pinning_env()
    if missing:
        warnings.warn(
            "patrolbook.repro: the CPU pinning environment is not set ("
            + ", ".join(missing)
            + "). Numbers may differ in the last bits from the committed outputs. "
            "Start Jupyter with `make lab`, or run `make test` / `make execute`, which "
            "export these variables before torch and numpy are imported.",
            RuntimeWarning,
            stacklevel=2,
        )

    why = outputs_cpu_mismatch()
    if why:
        warnings.warn(
            f"patrolbook.repro: {why}. The book's outputs were computed on an x86-64 AMD CPU "
            "and reproduce on x86-64 AMD CPUs with and without AVX-512; on other CPUs the "
            "trained agents, and the numbers that follow from them, can differ from the "
            "book's (on the AVX-512 CPU they were first computed on, they did). See "
            "README.md, 'Why the Makefile pins the CPU code path'.",
            RuntimeWarning,
            stacklevel=2,
        )

    n = _default_threads() if threads is None else int(threads)
    if n < 1:
        raise ValueError(f"threads must be a positive integer, got {n}")

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)

    torch.set_num_threads(n)
    try:
        # Allowed only once per process and before any inter-op parallel work.
        torch.set_num_interop_threads(n)
    except RuntimeError:
        pass
    torch.use_deterministic_algorithms(True)
    return np.random.default_rng(seed)


def cpu_code_path() -> dict:
    """Which SIMD code paths torch and numpy use in this process, and the thread counts."""
    feats = _cpu_features()
    return {
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(),
        "numpy_X86_V4": bool(feats.get("X86_V4", False)),
        "numpy_AVX512F": bool(feats.get("AVX512F", False)),
        "numpy_AVX512_ICL": bool(feats.get("AVX512_ICL", False)),
        "numpy_AVX2": bool(feats.get("AVX2", False)),
        "numpy_openblas_core": openblas_core(),
        "torch_threads": torch.get_num_threads(),
        "torch_interop_threads": torch.get_num_interop_threads(),
        "deterministic_algorithms": torch.are_deterministic_algorithms_enabled(),
        "pinning_env_complete": not missing_pinning_env(),
    }


_DISTRIBUTIONS = (
    ("torch", "torch"),
    ("numpy", "numpy"),
    ("gymnasium", "gymnasium"),
    ("pymunk", "pymunk"),
    ("opencv", "opencv-python-headless"),
    ("matplotlib", "matplotlib"),
)


def _version(dist: str) -> str:
    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return "not installed"


def report() -> None:
    """Print library versions and the CPU code path (the last cell of every chapter)."""
    rows = [("python", platform.python_version())]
    rows += [(label, _version(dist)) for label, dist in _DISTRIBUTIONS]
    rows += list(cpu_code_path().items())
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
