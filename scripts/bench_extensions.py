"""Minimum-acceleration plans and 3-D formations, measured side by side in one run.

    python scripts/bench_extensions.py [--quick]

Prints every row of :func:`formqp.bench.acceleration_compare.run_acceleration` and
:func:`~formqp.bench.acceleration_compare.run_spatial` (cost against the closed form
or the full problem by IPOPT, and wall times), then per case and K the ratio of
IPOPT's time to Clarabel's and the O(h²) check: the gap to IPOPT at K over the gap
at 2K (about 4).
"""

from __future__ import annotations

import argparse
import math

from formqp.bench.acceleration_compare import run_acceleration, run_spatial


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smaller cases, no N = 25")
    args = parser.parse_args()
    rows = run_acceleration(args.quick) + run_spatial(args.quick)
    print(f"{'case':24}{'N':>4}{'K':>5}  {'method':26}{'cost':>18}{'rel. gap':>12}"
          f"{'time (ms)':>12}  status")
    for r in rows:
        print(f"{r['case']:24}{r['N']:>4}{r['K']:>5}  {r['method']:26}{r['cost']:>18.9f}"
              f"{r['rel_gap']:>12.3e}{1e3 * r['wall_time']:>12.1f}  {r['status']}")
    print("\ncase, K: IPOPT time / Clarabel time; gap(K) / gap(2K) against IPOPT")
    cases = sorted({(r["case"], r["K"]) for r in rows})
    for name, K in cases:
        pick = {r["method"]: r for r in rows if r["case"] == name and r["K"] == K}
        ipopt = next((r for m, r in pick.items() if m.startswith("ipopt")), None)
        ours = pick.get("clarabel")
        if ipopt is None or ours is None:
            continue
        speed = ipopt["wall_time"] / ours["wall_time"]
        gap = ours["cost"] - ipopt["cost"]
        twice = [r for r in rows if r["case"] == name and r["K"] == 2 * K]
        ratio = math.nan
        if twice:
            pair = {r["method"]: r for r in twice}
            full = next(r for m, r in pair.items() if m.startswith("ipopt"))
            ratio = gap / (pair["clarabel"]["cost"] - full["cost"])
        print(f"{name:24} K = {K:<4} IPOPT / Clarabel time {speed:8.1f}   gap {gap:+.3e}"
              f"   gap ratio {ratio:.3f}")


if __name__ == "__main__":
    main()
