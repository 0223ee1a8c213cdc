#!/usr/bin/env python3
"""The simulation study of Khadem et al. (T-RO 2020, Sec. IV, Figs. 5 and 6): the NMPC against
the resolved-rate Jacobian and damped-least-squares baselines on the straight line
(`paper-linear`) and on the circle near the workspace limits and instabilities
(`paper-circle`), each on a plant with Young's and shear moduli perturbed by up to +-10%.

Every run is `ctr.simulate` (the same runs as `ctr-control sim SCENARIO --controller C`),
several at a time on Python threads (the simulator releases the GIL); the figures are
`ctr.plot.plot_simulation` (desired and actual tip paths, tip errors, joints with their
limits). Writes `<scenario>.png` and `<scenario>.json` (the summaries) to `--output` and
prints one JSON line with the summaries.

    python examples/paper_simulation.py --output out/paper_simulation
    python examples/paper_simulation.py --quick      # 1.5 s of each trajectory (tests)

`--quick` (or the environment variable CTR_EXAMPLE_QUICK=1) keeps the speed of each
trajectory and shortens it to its first `--quick-duration` seconds.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Dict, List, Tuple

import ctr

REPO = Path(__file__).resolve().parents[1]
SCENARIOS = ["paper-linear", "paper-circle"]
CONTROLLERS = [("mpc", "NMPC (K = 5)"), ("jacobian", "Jacobian"), ("dls", "DLS")]


def shortened(scenario: Dict[str, Any], duration_s: float) -> Dict[str, Any]:
    """The scenario's first `duration_s` seconds, at the same speed along the same path."""
    traj = dict(scenario["trajectory"])
    kind = traj["type"]
    if kind == "linear":
        f = min(1.0, duration_s / traj["duration_s"])
        start = traj.get("from_m", [0.0, 0.0, 0.0])
        traj["to_m"] = [a + f * (b - a) for a, b in zip(start, traj["to_m"])]
        traj["duration_s"] *= f
    elif kind in ("circle", "helix"):
        traj["turns"] = min(traj.get("turns", 1.0), duration_s / traj["period_s"])
    else:
        raise ValueError(f"cannot shorten a {kind!r} trajectory")
    return dict(scenario, trajectory=traj, settle_s=0.0)


def run(job: Tuple[Dict[str, Any], str]) -> ctr.SimResult:
    scenario, controller = job
    return ctr.simulate(scenario, controller=controller)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--output", type=Path, default=REPO / "out" / "paper_simulation")
    ap.add_argument("--scenarios", nargs="+", default=SCENARIOS)
    ap.add_argument("--quick", action="store_true",
                    default=os.environ.get("CTR_EXAMPLE_QUICK", "") not in ("", "0"))
    ap.add_argument("--quick-duration", type=float, default=1.5, help="seconds (--quick)")
    ap.add_argument("--seed", type=int, default=None, help="plant seed (default: the scenario's)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import ctr.plot

    args.output.mkdir(parents=True, exist_ok=True)
    jobs: List[Tuple[Dict[str, Any], str]] = []
    for name in args.scenarios:
        sc = ctr.read_scenario(REPO / "config" / "scenarios" / f"{name}.toml")
        if args.seed is not None:
            sc["plant"]["seed"] = args.seed
        if args.quick:
            sc = shortened(sc, args.quick_duration)
        jobs += [(sc, c) for c, _ in CONTROLLERS]
    t0 = time.perf_counter()
    with ThreadPoolExecutor(max_workers=args.threads) as pool:
        results = list(pool.map(run, jobs))
    elapsed = time.perf_counter() - t0

    summary: Dict[str, List[Dict[str, Any]]] = {}
    for k, name in enumerate(args.scenarios):
        runs = results[k * len(CONTROLLERS):(k + 1) * len(CONTROLLERS)]
        fig = ctr.plot.plot_simulation(runs, labels=[label for _, label in CONTROLLERS],
                                       title=f"{name}: {jobs[k * len(CONTROLLERS)][0]['description']}")
        fig.savefig(args.output / f"{name}.png", dpi=110)
        plt.close(fig)
        summary[name] = [r.summary for r in runs]
        (args.output / f"{name}.json").write_text(json.dumps(summary[name], indent=2) + "\n")
        print(f"{name}:")
        for (_, label), r in zip(CONTROLLERS, runs):
            s = r.summary
            print(f"  {label:<14} mean {s['mean_error_mm']:7.3f} mm  rmse {s['rmse_mm']:7.3f} mm"
                  f"  max {s['max_error_mm']:7.3f} mm  violations {s['violations']:3d}"
                  f"  snaps {s['snaps']}  {s['step_ms_mean']:6.1f} ms/step")
    print(json.dumps({"quick": args.quick, "seconds": round(elapsed, 2), "summaries": summary}))


if __name__ == "__main__":
    main()
