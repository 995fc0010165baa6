"""A grid picture of sample settled configurations of a dataset, to see the folds.

Configurations are picked evenly over the severity ranking (least to most occluded, left to
right, top to bottom) and drawn in 3D, the surface coloured by height so that layers lying
on top of other layers stand out; each panel's title gives its index, scene family (where the
dataset records it), severity and area ratio.
Drawn with matplotlib's object API (Figure + Agg canvas): no pyplot global state.

Example:
    >>> import tempfile
    >>> import jaxtouch
    >>> save_dataset_picture(jaxtouch.core.data.load("cloth"), Path(tempfile.mkdtemp()) / "cloth.png", n=12).name
    'cloth.png'
"""

from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np

from jaxtouch.core.data import Dataset
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.fileio import atomic_path


def pick_by_severity(severity: np.ndarray, n: int) -> np.ndarray:
    """Indices of n configurations spread evenly over the severity ranking, ascending."""
    order = np.argsort(severity, kind="stable")
    return order[np.unique(np.round(np.linspace(0, len(order) - 1, n)).astype(int))]


def dataset_figure(dataset: Dataset, n: int = 12, *, columns: int | None = None, panel: float = 3.2):
    """The matplotlib Figure of n sample configurations (see the module docstring)."""
    from matplotlib import colormaps
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    from jaxtouch.core.mesh import is_polyline, polyline_edges, surface_faces

    spec = dataset.spec
    picks = pick_by_severity(dataset.severity, min(n, len(dataset)))
    columns = columns or min(4, len(picks))
    rows = math.ceil(len(picks) / columns)
    fig = Figure(figsize=(panel * columns, panel * rows), dpi=100)
    cmap = colormaps["viridis"]
    for k, i in enumerate(picks):
        x = dataset.positions[i].astype(np.float64)
        z = x[:, 2]
        norm = Normalize(float(z.min()), float(max(z.max(), z.min() + 1e-6)))
        ax = fig.add_subplot(rows, columns, k + 1, projection="3d")
        if is_polyline(spec):
            e = polyline_edges(spec)
            ax.add_collection3d(Line3DCollection(x[e], colors=cmap(norm(z[e].mean(1))), linewidths=3))
            ax.scatter(*x.T, c=z, cmap=cmap, norm=norm, s=6, depthshade=False)
        else:
            f = surface_faces(spec)
            ax.add_collection3d(Poly3DCollection(x[f], facecolors=cmap(norm(z[f].mean(1))),
                                                 edgecolors=(0, 0, 0, 0.2), linewidths=0.2))
        centre = 0.5 * (x.max(0) + x.min(0))
        half = 0.5 * float(np.max(x.max(0) - x.min(0))) + 1e-3
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        z0 = max(0.0, centre[2] - 0.6 * half)
        ax.set_zlim(z0, z0 + 1.2 * half)
        # A flatter box and a zoom fill the panel: settled objects are wide and low.
        ax.set_box_aspect((1, 1, 0.6), zoom=1.35)
        ax.view_init(elev=55, azim=-60)
        ax.set_axis_off()
        family = f"{dataset.family[i]}  " if dataset.family is not None else ""
        ax.set_title(f"#{i}  {family}sev {dataset.severity[i]:.2f}  area {dataset.area_ratio[i]:.2f}", fontsize=9)
    from jaxtouch.sim.config import get_sim_config
    from jaxtouch.sim.severity import severity_name

    measure = dataset.sim_params.get("severity") or severity_name(get_sim_config(dataset.object))
    fig.suptitle(f"{dataset.object}: {len(picks)} of {len(dataset)} settled configurations, "
                 f"ascending severity ({measure.replace('_', ' ')}); colour = height", fontsize=11)
    fig.tight_layout()
    return fig


def save_dataset_picture(dataset: Dataset, path: str | os.PathLike, n: int = 12) -> Path:
    """Write the grid picture as a PNG, atomically; returns the path."""
    if n < 1:
        raise JaxtouchError(f"n must be at least 1, got {n}")
    check_png(path)
    return save_png(dataset_figure(dataset, n), path)


def check_png(path: str | os.PathLike) -> Path:
    """`path` as a Path; a JaxtouchError unless it names a .png file."""
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise JaxtouchError(f"output must be a .png file, got {path}")
    return path


def save_png(fig, path: str | os.PathLike) -> Path:
    """Write a matplotlib Figure to the .png `path` atomically (no half-written file); returns it."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    path = check_png(path)
    with atomic_path(path) as tmp:
        FigureCanvasAgg(fig).print_png(str(tmp))
    return path
