#!/usr/bin/env python3
"""Workspace and stability map of a concentric tube robot (default: the Table I robot of
Khadem et al., T-RO 2020).

1. Workspace: `--samples` joint configurations drawn within the joint limits are solved in
   batches on `--threads` Python threads (the solves release the GIL); the tips are plotted in
   3-D, coloured by the elastic stability measure (positive: stable, near 0: about to snap).
2. Stability map: over a `--grid` x `--grid` grid of the rotations of tubes 2 and 3
   (tube 1 at 0, the translations fixed), one `ctr.sweep` task per grid row follows the branch
   along the row; the map shows the stability measure and marks snaps.
3. The robot's shape at the least and the most stable sampled configuration.

Writes workspace.png, stability_map.png, shapes.png and workspace_map.npz to `--output`, and
prints a JSON summary.

    python examples/workspace_map.py --samples 2000 --grid 41 --output out/workspace_map
"""

from __future__ import annotations

import argparse
import json
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Dict, List

import numpy as np

import ctr

REPO = Path(__file__).resolve().parents[1]


def stability_row(robot: ctr.Robot, betas: List[float], theta2: float,
                  theta3: List[float]) -> Dict[str, List[float]]:
    """One row of the stability map: follow the branch along theta3 at fixed theta2."""
    path = np.array([[*betas, 0.0, theta2, t] for t in theta3])
    out = robot.follow(path)
    return {"stability": out.stability.tolist(), "snapped": out.snapped.tolist(),
            "tip_z": out.tip[:, 2].tolist()}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", type=Path, default=REPO / "config" / "robots" / "khadem2020.toml")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--grid", type=int, default=41)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--workers", type=int, default=2, help="processes of the sweep")
    ap.add_argument("--seed", type=int, default=2020)
    ap.add_argument("--betas", type=float, nargs="+", default=None,
                    help="fixed translations of the map (default: mid-stroke)")
    ap.add_argument("--output", type=Path, default=REPO / "out" / "workspace_map")
    args = ap.parse_args()

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    import ctr.plot

    robot = ctr.Robot.from_toml(args.robot)
    n = robot.n_tubes
    if n < 3:
        raise SystemExit("the stability map turns tubes 2 and 3: needs a robot with >= 3 tubes")
    args.output.mkdir(parents=True, exist_ok=True)

    # 1. workspace, batches on threads
    t0 = time.perf_counter()
    q = robot.sample_joints(args.samples, seed=args.seed)
    chunks = np.array_split(q, max(1, args.threads * 4))
    with ThreadPoolExecutor(max_workers=args.threads) as pool:
        batches = list(pool.map(robot.solve_batch, chunks))
    tips = np.concatenate([b.tip for b in batches])
    stability = np.concatenate([b.stability for b in batches])
    converged = np.concatenate([b.converged for b in batches])
    t_workspace = time.perf_counter() - t0
    ax = ctr.plot.plot_tips(tips[converged], stability[converged], label="stability measure")
    ax.set_title(f"{robot.name}: {converged.sum()} sampled tips")
    ax.figure.savefig(args.output / "workspace.png", dpi=120)
    plt.close(ax.figure)

    # 2. stability map through ctr.sweep (a local process pool)
    t0 = time.perf_counter()
    if args.betas is None:
        lo = np.asarray(robot.limits["min_base_m"])
        hi = np.array([-robot.limits["entry_margin_m"] - k * robot.limits["collar_gap_m"]
                       for k in range(n - 1, -1, -1)])
        betas = list(np.sort(0.5 * (lo + hi)))
    else:
        betas = list(args.betas)
    robot.check_joints([*betas, *([0.0] * n)])
    angles = np.linspace(-np.pi, np.pi, args.grid)
    if n > 3:
        raise SystemExit("the map is drawn for 3-tube robots")
    rows = ctr.sweep(stability_row,
                     [{"robot": robot, "betas": betas, "theta2": float(t2),
                       "theta3": angles.tolist()} for t2 in angles],
                     max_workers=args.workers)
    stab_map = np.array([r["stability"] for r in rows])
    snap_map = np.array([r["snapped"] for r in rows])
    t_map = time.perf_counter() - t0
    fig, axm = plt.subplots()
    im = axm.imshow(stab_map, origin="lower", extent=(-np.pi, np.pi, -np.pi, np.pi),
                    cmap="RdYlGn", aspect="auto")
    if snap_map.any():
        i, j = np.nonzero(snap_map)
        axm.scatter(angles[j], angles[i], marker="x", color="k", s=12, label="snap")
        axm.legend(loc="upper right")
    axm.set_xlabel("theta_3 (rad)")
    axm.set_ylabel("theta_2 (rad)")
    axm.set_title(f"stability measure, beta = {np.round(betas, 3).tolist()} m")
    fig.colorbar(im, ax=axm)
    fig.savefig(args.output / "stability_map.png", dpi=120)
    plt.close(fig)

    # 3. shapes at the least and most stable sampled configurations
    ok = np.flatnonzero(converged)
    least, most = ok[np.argmin(stability[ok])], ok[np.argmax(stability[ok])]
    fig = plt.figure()
    ax3 = fig.add_subplot(projection="3d")
    ctr.plot.plot_robot(robot.solve(q[least]), ax=ax3, label="least stable")
    ctr.plot.plot_robot(robot.solve(q[most]), ax=ax3, frame=True, label="most stable",
                        colors=[f"C{n + i}" for i in range(n)])
    ax3.legend(fontsize=6)
    fig.savefig(args.output / "shapes.png", dpi=120)
    plt.close(fig)

    np.savez(args.output / "workspace_map.npz", q=q, tips=tips, stability=stability,
             converged=converged, angles=angles, betas=np.array(betas), stability_map=stab_map,
             snap_map=snap_map)
    summary = {
        "robot": robot.name,
        "samples": int(args.samples),
        "converged": int(converged.sum()),
        "min_stability": float(stability[ok].min()) if len(ok) else None,
        "workspace_seconds": round(t_workspace, 3),
        "grid": int(args.grid),
        "map_snaps": int(snap_map.sum()),
        "map_min_stability": float(stab_map.min()),
        "map_seconds": round(t_map, 3),
        "output": str(args.output),
    }
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
