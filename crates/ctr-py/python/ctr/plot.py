"""``ctr.plot``: figures of robot shapes and of closed-loop tracking results (matplotlib, an
optional dependency: ``pip install './crates/ctr-py[plot]'``).

Shape functions draw into a given 3-D axes (``ax``) or a new figure and return the axes. The
tracking functions take ``ctr.simulate`` results, as the paper's Figs. 5 and 6: the desired
and actual tip paths (``plot_tracking``), the tip error over time (``plot_tracking_error``),
the joints with their limits (``plot_joints``), or all three in one figure
(``plot_simulation``).
"""

from __future__ import annotations

from typing import Any, List, Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._ctr import Robot, SimResult, Solution

# matplotlib's 3-D axes (mpl_toolkits.mplot3d.axes3d.Axes3D) ship no type information
Axes3D = Any


def _pyplot() -> Any:
    try:
        import matplotlib.pyplot as plt
    except ImportError as e:  # pragma: no cover - exercised only without matplotlib
        raise ImportError(
            "ctr.plot needs matplotlib: pip install matplotlib (or the `plot` extra of ctr)"
        ) from e
    return plt


def _axes(ax: Optional[Axes3D]) -> Axes3D:
    if ax is not None:
        if getattr(ax, "name", None) != "3d":
            raise ValueError("`ax`: expected a 3-D axes (projection='3d')")
        return ax
    plt = _pyplot()
    fig = plt.figure()
    return fig.add_subplot(projection="3d")


def tube_segments(solution: Solution, s: NDArray[np.float64]) -> NDArray[np.int64]:
    """For backbone arc lengths ``s`` (M,), the 0-based index of the outermost tube present
    at each sample (tube i is present for ``s <= beta_i + L_i``)."""
    robot = solution.robot
    n = robot.n_tubes
    q = solution.q
    ends = np.array([q[i] + robot.tubes[i]["length_m"] for i in range(n)])
    present = s[:, None] <= ends[None, :] + 1e-12
    # outermost present tube: the largest index that is present (tube 1 is always present)
    idx = np.where(present, np.arange(n)[None, :], 0).max(axis=1)
    return np.asarray(idx, dtype=np.int64)


def set_equal_aspect(ax: Axes3D, points: ArrayLike) -> None:
    """Makes one metre equally long on the three axes, around ``points`` (M, 3) and every
    line already drawn in ``ax``."""
    drawn = [np.asarray(ln.get_data_3d(), dtype=np.float64).T for ln in ax.get_lines()]
    p = np.concatenate([np.asarray(points, dtype=np.float64).reshape(-1, 3), *drawn])
    lo, hi = p.min(axis=0), p.max(axis=0)
    centre, half = (lo + hi) / 2, max(float((hi - lo).max()) / 2, 1e-3)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    ax.set_box_aspect((1, 1, 1))


def plot_robot(
    solution: Union[Solution, Robot],
    q: Optional[ArrayLike] = None,
    *,
    step: float = 1e-3,
    ax: Optional[Axes3D] = None,
    frame: bool = False,
    frame_length: float = 0.01,
    label: Optional[str] = None,
    colors: Optional[Sequence[str]] = None,
) -> Axes3D:
    """Draws the backbone of a load-free solution in 3-D, each part in the colour of the
    outermost tube there and with a line width growing with that tube's radius; marks the
    entry point and the tip, and with ``frame=True`` the tip frame (x red, y green, tangent
    blue, ``frame_length`` metres long). Pass a ``Solution``, or a ``Robot`` and joints ``q``
    (solved cold). ``colors``: one matplotlib colour per tube (default C0, C1, ...); ``label``
    prefixes the legend entries (to tell several robots in one axes apart). Returns the axes.
    """
    if isinstance(solution, Robot):
        if q is None:
            raise TypeError("`q`: joints are needed when plotting a Robot")
        solution = solution.solve(q)
    elif not isinstance(solution, Solution):
        raise TypeError(
            f"`solution`: expected a ctr.Solution or ctr.Robot, got {type(solution).__name__}"
        )
    ax = _axes(ax)
    bb = solution.frames(step)
    s, p = bb.s, bb.position
    seg = tube_segments(solution, s)
    robot = solution.robot
    radii = np.array([t["outer_radius_m"] for t in robot.config["tubes"]])
    widths = 1.0 + 3.0 * radii / radii.max()
    colours = list(colors) if colors is not None else [f"C{i}" for i in range(robot.n_tubes)]
    if len(colours) != robot.n_tubes:
        raise ValueError(f"`colors`: expected {robot.n_tubes} colours, got {len(colours)}")
    for i in range(robot.n_tubes):
        mask = seg == i
        if not mask.any():
            continue
        idx = np.flatnonzero(mask)
        # include the previous sample so that consecutive parts join up
        start = max(int(idx[0]) - 1, 0)
        part = p[start : int(idx[-1]) + 1]
        name = robot.tubes[i]["name"]
        tube_label = f"tube {i + 1} ({name})" if label is None else f"{label}: tube {i + 1}"
        ax.plot(part[:, 0], part[:, 1], part[:, 2], color=colours[i], lw=widths[i], label=tube_label)
    first = "entry" not in ax.get_legend_handles_labels()[1]
    ax.scatter([0.0], [0.0], [0.0], color="k", marker="s", s=20,
               label="entry" if first else "_nolegend_")
    ax.scatter([p[-1, 0]], [p[-1, 1]], [p[-1, 2]], color="k", marker="o", s=20,
               label="tip" if first else "_nolegend_")
    if frame:
        r = solution.rotation
        for k, c in enumerate(("r", "g", "b")):
            e = p[-1] + frame_length * r[:, k]
            ax.plot([p[-1, 0], e[0]], [p[-1, 1], e[1]], [p[-1, 2], e[2]], color=c, lw=1)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    set_equal_aspect(ax, p)
    return ax


def plot_robots(
    solutions: Sequence[Solution],
    *,
    step: float = 1e-3,
    ax: Optional[Axes3D] = None,
    alpha: float = 0.6,
) -> Axes3D:
    """Draws the backbones of several load-free solutions (for example along a path) in one
    colour each. Returns the axes."""
    ax = _axes(ax)
    points = [np.zeros((1, 3))]
    for k, sol in enumerate(solutions):
        p = sol.backbone(step)
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=f"C{k % 10}", alpha=alpha)
        points.append(p)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    set_equal_aspect(ax, np.concatenate(points))
    return ax


def plot_tips(
    tips: ArrayLike,
    values: Optional[ArrayLike] = None,
    *,
    ax: Optional[Axes3D] = None,
    label: str = "",
    cmap: str = "viridis",
) -> Axes3D:
    """Scatters tip positions ``tips`` (M, 3), coloured by ``values`` (M,) with a colour bar
    named ``label`` (e.g. a workspace coloured by the stability measure). Returns the axes."""
    t = np.asarray(tips, dtype=np.float64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"`tips`: expected shape (M, 3), got {t.shape}")
    ax = _axes(ax)
    if values is None:
        ax.scatter(t[:, 0], t[:, 1], t[:, 2], s=4)
    else:
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (t.shape[0],):
            raise ValueError(f"`values`: expected shape ({t.shape[0]},), got {v.shape}")
        sc = ax.scatter(t[:, 0], t[:, 1], t[:, 2], c=v, s=4, cmap=cmap)
        ax.figure.colorbar(sc, ax=ax, label=label, shrink=0.7)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    set_equal_aspect(ax, t)
    return ax


def _results(results: Union[SimResult, Sequence[SimResult]]) -> List[SimResult]:
    rs = [results] if isinstance(results, SimResult) else list(results)
    if not rs:
        raise ValueError("`results`: expected at least one ctr.SimResult")
    for k, r in enumerate(rs):
        if not isinstance(r, SimResult):
            raise TypeError(f"`results[{k}]`: expected a ctr.SimResult, got {type(r).__name__}")
    return rs


def _check_result(result: SimResult) -> None:
    if not isinstance(result, SimResult):
        raise TypeError(f"`result`: expected a ctr.SimResult, got {type(result).__name__}")
    if len(result) == 0:
        raise ValueError("`result`: the simulation has no samples")


def plot_tracking(
    result: SimResult,
    *,
    ax: Optional[Axes3D] = None,
    label: Optional[str] = None,
    color: Optional[str] = None,
    desired: bool = True,
) -> Axes3D:
    """Draws the actual tip path of a simulation in 3-D (in mm), and the desired path (black,
    dashed) unless ``desired=False`` or the axes already show one; as the paper's tracking
    figures. ``label``: the legend entry (default: the controller's name). Call it once per
    result to compare controllers in one axes. Returns the axes."""
    _check_result(result)
    ax = _axes(ax)
    mm = 1e3
    d, a = result.desired * mm, result.actual * mm
    if desired and "desired" not in ax.get_legend_handles_labels()[1]:
        ax.plot(d[:, 0], d[:, 1], d[:, 2], "k--", lw=1.0, label="desired")
    ax.plot(a[:, 0], a[:, 1], a[:, 2], color=color, lw=1.2,
            label=result.controller if label is None else label)
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    set_equal_aspect(ax, np.concatenate([d, a]))
    ax.legend(loc="upper left", fontsize="small")
    return ax


def plot_tracking_error(
    result: SimResult,
    *,
    ax: Optional[Any] = None,
    label: Optional[str] = None,
    color: Optional[str] = None,
) -> Any:
    """Draws the tip error |actual - desired| of a simulation over time (mm vs s) into a 2-D
    axes (or a new figure), marking samples where the plant snapped. Returns the axes."""
    _check_result(result)
    if ax is None:
        ax = _pyplot().figure().add_subplot()
    elif getattr(ax, "name", None) == "3d":
        raise ValueError("`ax`: expected a 2-D axes")
    t, e = result.t, result.error * 1e3
    line = ax.plot(t, e, color=color, lw=1.2,
                   label=result.controller if label is None else label)[0]
    snapped = result.snapped
    if snapped.any():
        ax.plot(t[snapped], e[snapped], "x", color=line.get_color(), ms=6,
                label=f"{line.get_label()}: snap")
    ax.set_xlabel("t (s)")
    ax.set_ylabel("tip error (mm)")
    ax.legend(fontsize="small")
    return ax


def joint_names(n_joints: int) -> List[str]:
    """Axis labels of the joints ``beta_1..beta_N`` (mm) and ``theta_1..theta_N`` (deg)."""
    n = n_joints // 2
    return ([f"beta_{i + 1} (mm)" for i in range(n)]
            + [f"theta_{i + 1} (deg)" for i in range(n)])


def plot_joints(
    result: SimResult,
    *,
    axes: Optional[Sequence[Any]] = None,
    label: Optional[str] = None,
    color: Optional[str] = None,
    limits: bool = True,
) -> List[Any]:
    """Draws every joint of a simulation over time (translations in mm, rotations in deg),
    from the start joints at t = 0, with the joint limits as red dashed lines (``limits``);
    as the paper's joint figures. ``axes``: 2N 2-D axes to draw into (default: a new figure
    with one row per tube, translations left, rotations right). Returns the axes."""
    _check_result(result)
    q = np.vstack([result.start_q[None, :], result.q])
    t = np.concatenate([[0.0], result.t])
    nj = q.shape[1]
    n = nj // 2
    if axes is None:
        fig = _pyplot().figure(figsize=(9.0, 2.2 * n))
        grid = fig.subplots(n, 2, sharex=True, squeeze=False)
        axes_list = [grid[i, 0] for i in range(n)] + [grid[i, 1] for i in range(n)]
    else:
        axes_list = list(axes)
        if len(axes_list) != nj:
            raise ValueError(f"`axes`: expected {nj} axes (one per joint), got {len(axes_list)}")
    scale = np.array([1e3] * n + [180.0 / np.pi] * n)
    bounds = result.joint_bounds * scale[:, None]
    names = joint_names(nj)
    for j, ax in enumerate(axes_list):
        ax.plot(t, q[:, j] * scale[j], color=color, lw=1.2,
                label=result.controller if label is None else label)
        if limits:
            for b in bounds[j]:
                if np.isfinite(b) and not any(
                        getattr(ln, "_ctr_limit", None) == float(b) for ln in ax.get_lines()):
                    ln = ax.axhline(float(b), color="r", ls="--", lw=0.8)
                    ln._ctr_limit = float(b)  # drawn once per axes
        ax.set_ylabel(names[j])
    for ax in (axes_list[n - 1], axes_list[nj - 1]):
        ax.set_xlabel("t (s)")
    axes_list[0].legend(fontsize="small")
    return axes_list


def plot_simulation(
    results: Union[SimResult, Sequence[SimResult]],
    *,
    title: Optional[str] = None,
    labels: Optional[Sequence[str]] = None,
) -> Any:
    """One figure of one or several simulations of the same scenario (e.g. MPC, Jacobian and
    DLS), as the paper's Figs. 5 and 6: the desired and actual tip paths in 3-D, the tip errors
    over time, and every joint with its limits. Returns the figure."""
    rs = _results(results)
    if labels is not None and len(labels) != len(rs):
        raise ValueError(f"`labels`: expected {len(rs)} labels, got {len(labels)}")
    nj = rs[0].q.shape[1]
    for k, r in enumerate(rs):
        if r.q.shape[1] != nj or r.scenario != rs[0].scenario:
            raise ValueError(f"`results[{k}]`: a run of another scenario or robot")
    n = nj // 2
    plt = _pyplot()
    fig = plt.figure(figsize=(13.0, 2.4 * max(n, 2) + 1.0))
    grid = fig.add_gridspec(max(n, 2), 4)
    ax3 = fig.add_subplot(grid[: max(n, 2) // 2 + max(n, 2) % 2, :2], projection="3d")
    axe = fig.add_subplot(grid[max(n, 2) // 2 + max(n, 2) % 2:, :2])
    jax = [fig.add_subplot(grid[i, 2]) for i in range(n)] + [
        fig.add_subplot(grid[i, 3]) for i in range(n)]
    for k, r in enumerate(rs):
        lab = None if labels is None else labels[k]
        c = f"C{k % 10}"
        plot_tracking(r, ax=ax3, label=lab, color=c)
        plot_tracking_error(r, ax=axe, label=lab, color=c)
        plot_joints(r, axes=jax, label=lab, color=c)
    fig.suptitle(title if title is not None else f"{rs[0].scenario}")
    fig.tight_layout()
    return fig


__all__ = [
    "plot_robot",
    "plot_robots",
    "plot_tips",
    "tube_segments",
    "set_equal_aspect",
    "plot_tracking",
    "plot_tracking_error",
    "plot_joints",
    "plot_simulation",
    "joint_names",
]
