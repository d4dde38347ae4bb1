"""Independent tasks run side by side, one process each, with the results in order.

A task's result must depend only on its arguments (every episode here is seeded, every
training run fixes its own seeds and thread count), so running tasks side by side gives
the same numbers as one after another; only the wall time changes.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor


def pool_map(fn: Callable, args: Iterable[tuple], workers: int = 2) -> Iterator:
    """``fn(*a)`` for each tuple ``a`` of `args`, yielded in the order of `args`.

    With more than one task and `workers` > 1 the tasks run in up to `workers` spawned
    processes (a forked torch can hang in its thread pool), so `fn` must be importable: a
    function of a module, not a lambda; call it from a notebook or a script file.
    Otherwise they run here.
    """
    args = [tuple(a) for a in args]
    if workers < 2 or len(args) < 2:
        yield from (fn(*a) for a in args)
        return
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(min(workers, len(args)), mp_context=ctx) as pool:
        yield from pool.map(fn, *zip(*args))
