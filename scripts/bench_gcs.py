"""Drake's GCS next to the global mode's route search, on the same cells.

For each feasible case of the global benchmark (:mod:`formqp.bench.global_cases`)
the global mode plans, then Drake's graph of convex sets searches the same cells
for the minimum-energy path (its convex relaxation and rounding, with its bundled
Clarabel; :mod:`formqp.bench.gcs_peer`). Printed per case: the route plan's cost
(before the polish), the polished cost, GCS's cost, Drake's convex problem on the
global mode's route alone ("on route": free switch times, one straight move per
cell), and the ratios; the route
search's time (cells, graph, route QPs), the polish's, GCS's (build and solve) and
the ratio, measured side by side in one run. Needs ``pip install formqp[gcs]``.

    python scripts/bench_gcs.py                    # every 4th feasible case of 64, K = 50
    python scripts/bench_gcs.py --every 1 --csv gcs.csv
"""

from __future__ import annotations

import argparse
import csv
import math

import numpy as np

from formqp.bench.gcs_peer import GCS_COLUMNS, available, compare_case
from formqp.bench.global_cases import cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--cases", type=int, default=64)
    parser.add_argument("--steps", type=int, default=50)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--every", type=int, default=4, help="take every n-th feasible case")
    parser.add_argument("--csv", default=None, help="write every row to this file")
    args = parser.parse_args()
    if not available():
        raise SystemExit("pydrake is not installed: pip install 'formqp[gcs]'")
    chosen = [c for c in cases(args.cases, args.seed) if c.feasible][::args.every]
    compare_case(chosen[0], 4)  # imports and Drake's first-call set-up, untimed
    rows = []
    print(f"{'case':<22}{'cells':>6}{'route':>9}{'polished':>10}{'GCS':>9}{'on route':>9}"
          f"{'GCS/route':>10}"
          f"{'GCS/pol':>9}{'search s':>9}{'polish s':>9}{'GCS s':>8}{'GCS/search':>11}")
    for c in chosen:
        r = compare_case(c, args.steps)
        rows.append(r)
        print(f"{r['case']:<22}{r['cells']:>6}{r['route_cost']:>9.4f}{r['polished_cost']:>10.4f}"
              f"{r['gcs_cost']:>9.4f}{r['gcs_on_route']:>9.4f}{r['gcs_vs_route']:>10.3f}{r['gcs_vs_polished']:>9.3f}"
              f"{r['search_time']:>9.3f}{r['polish_time']:>9.3f}{r['gcs_time']:>8.2f}"
              f"{r['gcs_vs_search_time']:>11.1f}  {r['status']}", flush=True)
    ok = [r for r in rows if r["status"] == "ok"]
    if ok:
        def med(key: str) -> float:
            return float(np.median([r[key] for r in ok if math.isfinite(r[key])]))
        print(f"\n{len(ok)} of {len(rows)} solved by GCS; median GCS/route cost "
              f"{med('gcs_vs_route'):.3f}, GCS/polished {med('gcs_vs_polished'):.3f}, "
              f"GCS/search time {med('gcs_vs_search_time'):.1f}; GCS below the route plan "
              f"on {sum(r['gcs_vs_route'] < 1 for r in ok)}, below the polished plan on "
              f"{sum(r['gcs_vs_polished'] < 1 for r in ok)}")
    if args.csv:
        with open(args.csv, "w", newline="") as fh:
            out = csv.DictWriter(fh, fieldnames=GCS_COLUMNS)
            out.writeheader()
            out.writerows(rows)


if __name__ == "__main__":
    main()
