"""The paper's figures as PNG, drawn only from result files (JSON / NPZ) in the results directory.

(a) `qualitative.png`: the most crumpled test cloths from 15 touches: ground truth, the
    reconstruction from random touches, from active (learned) touches, coloured by
    per-vertex error, touches marked.
(b) `active_budget.png`: % error reduction over random vs the number of touches, one curve
    per policy, mean over seeds with std shading, one panel per object.
(c) `occlusion.png`: the learned and oracle gains per severity third, cloth and rope, with
    the paper's cloth values marked.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from jaxtouch.core.fileio import atomic_path
from jaxtouch.experiments import paper
from jaxtouch.experiments.claims import gp_policy
from jaxtouch.experiments.tables import OUR_POLICY_NAMES

POLICY_COLORS = {"random": "0.5", "variance": "tab:orange", "gpis": "tab:green", "gp": "tab:olive",
                 "learned": "tab:blue", "oracle": "tab:red"}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    _pyplot().close(fig)
    return path


def qualitative(raw: dict[str, np.ndarray], grid_shape: tuple[int, ...], path: str | os.PathLike) -> Path:
    """Figure (a) from the arrays of `qualitative.npz`."""
    plt = _pyplot()
    truth = raw["truth"]
    n = truth.shape[0]
    columns = [("ground truth", None), ("random touches", "random"), ("active (learned) touches", "learned")]
    vmax = max(float(raw[f"{p}_vertex_error"].max()) for _, p in columns if p)
    fig = plt.figure(figsize=(4.2 * len(columns), 3.8 * n))
    for row in range(n):
        limits = [(truth[row, :, a].min(), truth[row, :, a].max()) for a in range(3)]
        for col, (title, policy) in enumerate(columns):
            ax = fig.add_subplot(n, len(columns), row * len(columns) + col + 1, projection="3d")
            x = truth[row] if policy is None else raw[f"{policy}_mean"][row]
            colour = None if policy is None else raw[f"{policy}_vertex_error"][row]
            grid = [s for s in grid_shape if s > 1]
            if len(grid) == 2:
                xs = x.reshape(*grid, 3)
                if colour is None:
                    ax.plot_surface(xs[..., 0], xs[..., 1], xs[..., 2], color="0.75", edgecolor="0.35", linewidth=0.2)
                else:
                    cmap = plt.get_cmap("viridis")
                    faces = cmap(np.clip(colour.reshape(*grid) / vmax, 0, 1))
                    ax.plot_surface(xs[..., 0], xs[..., 1], xs[..., 2], facecolors=faces, edgecolor="none",
                                    shade=False, rstride=1, cstride=1)
            else:
                ax.scatter(x[:, 0], x[:, 1], x[:, 2], c=colour if colour is not None else "0.5",
                           cmap="viridis", vmin=0, vmax=vmax, s=8)
            if policy is not None:
                touched = raw[f"{policy}_touch_positions"][row]
                ax.scatter(touched[:, 0], touched[:, 1], touched[:, 2], c="red", marker="x", s=30, depthshade=False)
                error = float(raw[f"{policy}_vertex_error"][row].mean())
                title = f"{title}\nE = {error * 1000:.1f} mm"
            else:
                title = f"test config {int(raw['test_ids'][row])} (severity {float(raw['severity'][row]):.2f})\n{title}"
            ax.set_title(title, fontsize=9)
            for a, setter in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
                lo, hi = limits[a]
                pad = 0.05 * max(hi - lo, 1e-3)
                setter(lo - pad, hi + pad)
            ax.set_xticks([]), ax.set_yticks([]), ax.set_zticks([])
    sm = plt.cm.ScalarMappable(cmap="viridis", norm=plt.Normalize(0, vmax * 1000))
    fig.colorbar(sm, ax=fig.axes, shrink=0.5, label="per-vertex error (mm)")
    fig.suptitle(f"{len(raw['random_vertex_ids'][0])} touches on the most crumpled test cloths (touches: red x)")
    return _save(fig, Path(path))


def active_budget(docs: dict[str, dict | None], path: str | os.PathLike) -> Path:
    """Figure (b) from the `active_<object>.json` documents (None: panel says not measured)."""
    plt = _pyplot()
    objects = list(docs)
    fig, axes = plt.subplots(1, len(objects), figsize=(4.6 * len(objects), 3.6), squeeze=False)
    for ax, obj in zip(axes[0], objects):
        doc = docs[obj]
        ax.axhline(0.0, color="0.5", lw=0.8)
        ax.set_title(obj)
        ax.set_xlabel("touches")
        if doc is None:
            ax.text(0.5, 0.5, "not measured", ha="center", transform=ax.transAxes)
            continue
        start = doc["initial_touches"]
        for name, curve in doc["reduction_curve"].items():
            if name == "random":
                continue
            k = np.arange(1, len(curve["mean"]) + 1)[start:]
            m, s = np.asarray(curve["mean"])[start:], np.asarray(curve["std"])[start:]
            info = doc["policies"][name]
            ax.plot(k, m, color=POLICY_COLORS.get(name), label=f"{OUR_POLICY_NAMES.get(name, name)} "
                                                               f"({info['n_configs']}x{info['seeds']})")
            ax.fill_between(k, m - s, m + s, color=POLICY_COLORS.get(name), alpha=0.2, lw=0)
        if obj == "cloth":
            # The paper's points, coloured as our policy they are compared with (its GP: gp_policy).
            for name, values in paper.TABLE2.items():
                ours = gp_policy(doc) if name == "gp" else name
                ax.scatter(list(values), list(values.values()), color=POLICY_COLORS[ours], marker="*", s=40,
                           edgecolor="k", linewidth=0.4, zorder=5)
        for b in doc["budgets"]:
            ax.axvline(b, color="0.85", lw=0.6, zorder=0)
        ax.legend(fontsize=7, loc="best")
    axes[0][0].set_ylabel("% error reduction vs random")
    fig.suptitle("Active sensing: mean over seeds, std shaded (configs x seeds); stars: the paper's cloth Table II",
                 fontsize=9)
    return _save(fig, Path(path))


def occlusion(doc: dict | None, path: str | os.PathLike) -> Path:
    """Figure (c) from `occlusion.json`."""
    plt = _pyplot()
    objects = ["cloth", "rope"]
    fig, axes = plt.subplots(1, len(objects), figsize=(4.6 * len(objects), 3.4), squeeze=False)
    thirds = ["least", "middle", "most"]
    for ax, obj in zip(axes[0], objects):
        node = ((doc or {}).get("objects") or {}).get(obj)
        ax.set_title(f"{obj}: gain per occlusion third")
        ax.axhline(0.0, color="0.5", lw=0.8)
        if node is None:
            ax.text(0.5, 0.5, "not measured", ha="center", transform=ax.transAxes)
            continue
        for j, policy in enumerate(("learned", "oracle")):
            gains = node["gain"].get(policy)
            if not gains:
                continue
            x = np.arange(3) + (j - 0.5) * 0.38
            m = [np.nan if g is None else g["mean"] for g in gains]
            s = [0.0 if g is None else g["std"] for g in gains]
            ax.bar(x, m, width=0.36, yerr=s, capsize=3, color=POLICY_COLORS[policy], label=policy)
            if obj == "cloth":
                lo, hi = paper.OCCLUSION_CLOTH[policy]
                ax.scatter([x[0], x[2]], [lo, hi], marker="*", s=70, color=POLICY_COLORS[policy], edgecolor="k",
                           zorder=5, label=f"{policy} (paper)")
        ax.set_xticks(np.arange(3), [f"{t}\noccluded" for t in thirds])
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("% error reduction vs random")
    return _save(fig, Path(path))
