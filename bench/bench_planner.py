"""The hindsight-optimal planner on PatrolAisle-v1: seconds per episode (entropy field + DP
+ plan), default grid, on three evaluation seeds. Budget: 20 s per episode (CPU time, which
a shared machine's load moves less than wall time).

Then the discretisation check, exempt from the budget: on one seed, halving both the
position step and the speed step must change the plan's return by under 1 %.
"""

from __future__ import annotations

import time

from patrolbook import planner
from patrolbook.config import PatrolConfig

SEEDS = (100_000, 100_001, 100_002)
BUDGET = 20.0  # s per episode
TOLERANCE = 0.01  # relative change of the return when both grid steps are halved


def _timed(f, *args, **kwargs):
    t0, c0 = time.perf_counter(), time.process_time()
    out = f(*args, **kwargs)
    return out, time.perf_counter() - t0, time.process_time() - c0


def main() -> int:
    cfg = PatrolConfig()
    worst, fields = 0.0, {}
    for seed in SEEDS:
        E, wall_f, cpu_f = _timed(planner.entropy_field, cfg, seed)
        plan, wall_p, cpu_p = _timed(planner.optimal_plan, cfg, seed, E=E)
        fields[seed] = E
        worst = max(worst, cpu_f + cpu_p)
        print(f"planner seed {seed}: {wall_f + wall_p:.1f} s wall, {cpu_f + cpu_p:.1f} s CPU "
              f"(field {cpu_f:.1f} s, DP + plan {cpu_p:.1f} s CPU); return {plan.ret:.4f}")
    ok_time = worst <= BUDGET
    print(f"  slowest episode {worst:.1f} s CPU; budget {BUDGET:.0f} s: "
          f"{'ok' if ok_time else 'OVER BUDGET'}")
    seed = SEEDS[0]
    base = planner.optimal_plan(cfg, seed, E=fields[seed])
    fine, wall, _ = _timed(planner.optimal_plan, cfg, seed, ds=planner.DS / 2,
                           levels_per_step=2 * planner.LEVELS_PER_STEP, E=fields[seed])
    change = abs(fine.ret - base.ret) / abs(base.ret)
    ok_grid = change < TOLERANCE
    print(f"discretisation, seed {seed}: ds {planner.DS:g} m, {planner.LEVELS_PER_STEP} levels "
          f"per a_max/fps step: {base.ret:.4f}; ds {planner.DS / 2:g} m, "
          f"{2 * planner.LEVELS_PER_STEP} levels: {fine.ret:.4f} ({wall:.0f} s); change "
          f"{100 * change:.2f} % (< {100 * TOLERANCE:.0f} %: {'ok' if ok_grid else 'FAILED'})")
    return 0 if ok_time and ok_grid else 1


if __name__ == "__main__":
    raise SystemExit(main())
