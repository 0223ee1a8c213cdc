"""``ctr.plot``: figures of robot shapes (matplotlib, an optional dependency:
``pip install './crates/ctr-py[plot]'``).

Every function draws into a given 3-D axes (``ax``) or a new figure, and returns the axes.
"""

from __future__ import annotations

from typing import Any, Optional, Sequence, Union

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._ctr import Robot, Solution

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


__all__ = ["plot_robot", "plot_robots", "plot_tips", "tube_segments", "set_equal_aspect"]
