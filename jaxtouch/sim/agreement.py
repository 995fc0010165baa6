"""Do two datasets of one object come from the same distribution? (MJX-warp against C MuJoCo.)

Self-colliding cloth is chaotic: the same world, stepped by two engines that agree to 1e-7 m over
a few dozen steps, can settle on one and not on the other, and lands in a different fold. What the
backends must share is therefore the *distribution* of what they make, which is what
`backend_agreement(a, b)` compares, for two datasets of one object (typically the same seed and
slots simulated by each backend):

- the settle rate per attempt (accepted / (accepted + rejected)), its binomial standard error,
  the ratio a / b, and the two-proportion z score of the difference;
- severity, area ratio and the face-down measure (`severity.face_down_fraction`): mean and
  quartiles of each, a histogram on shared bins, and the two-sample Kolmogorov-Smirnov statistic
  with its asymptotic p-value;
- per-vertex statistics of the settled positions: each vertex's mean and spread of height and its
  mean distance from the configuration's centroid (positions are compared through quantities that
  a random yaw and placement do not change), with the largest difference over vertices in units
  of its standard error.

`agreement_figure` draws the histograms and per-vertex maps of both side by side.

Example:
    >>> from jaxtouch.core import data
    >>> a, b = data.synthetic("cloth", 60, seed=0), data.synthetic("cloth", 60, seed=1)
    >>> r = backend_agreement(a, b)
    >>> sorted(r["distributions"]) == ["area_ratio", "face_down", "severity"]
    True
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from jaxtouch.core.data import Dataset
from jaxtouch.core.errors import JaxtouchError

HIST_BINS = 10
"""Shared bins of each histogram (over the two datasets' joint range)."""


def ks_two_sample(x: np.ndarray, y: np.ndarray) -> tuple[float, float]:
    """(D, p): the two-sample Kolmogorov-Smirnov statistic and its asymptotic two-sided p-value.

    D = max_t |F_x(t) - F_y(t)| over the pooled sample; p = Q_KS((sqrt(m) + 0.12 + 0.11 / sqrt(m)) D)
    with m = n_x n_y / (n_x + n_y) and Q_KS(l) = 2 sum_j (-1)^(j-1) exp(-2 j^2 l^2) (Numerical Recipes).
    """
    x, y = np.sort(np.asarray(x, np.float64)), np.sort(np.asarray(y, np.float64))
    if x.size == 0 or y.size == 0:
        raise JaxtouchError("the Kolmogorov-Smirnov test needs two non-empty samples")
    t = np.concatenate([x, y])
    d = float(np.max(np.abs(np.searchsorted(x, t, side="right") / x.size
                            - np.searchsorted(y, t, side="right") / y.size)))
    m = x.size * y.size / (x.size + y.size)
    lam = (math.sqrt(m) + 0.12 + 0.11 / math.sqrt(m)) * d
    if lam < 1e-3:
        return d, 1.0
    j = np.arange(1, 101)
    p = float(2.0 * np.sum((-1.0) ** (j - 1) * np.exp(-2.0 * j ** 2 * lam ** 2)))
    return d, float(min(max(p, 0.0), 1.0))


def settle_rate(dataset: Dataset) -> dict[str, Any]:
    """Accepted worlds over worlds tried, with its binomial standard error and the rejections."""
    tried = len(dataset) + int(dataset.n_rejected)
    p = len(dataset) / tried
    return {"backend": dataset.backend, "accepted": len(dataset), "tried": tried, "rate": p,
            "stderr": math.sqrt(p * (1.0 - p) / tried),
            "rejected_by_reason": dict(dataset.sim_params.get("rejected_by_reason", {}))}


def _summary(values: np.ndarray, bins: np.ndarray) -> dict[str, Any]:
    q = np.quantile(values, [0.25, 0.5, 0.75])
    return {"mean": float(values.mean()), "quartiles": [float(v) for v in q],
            "histogram": np.histogram(values, bins)[0].tolist()}


def vertex_statistics(dataset: Dataset) -> dict[str, np.ndarray]:
    """Per vertex, over configurations: mean and std of height, mean distance from the centroid,
    and the standard error of each mean (metres; arrays of shape (V,))."""
    x = np.asarray(dataset.positions, np.float64)                       # (n, V, 3)
    height = x[..., 2]
    radius = np.linalg.norm(x - x.mean(axis=1, keepdims=True), axis=-1)
    n = x.shape[0]
    return {"height_mean": height.mean(0), "height_std": height.std(0),
            "radius_mean": radius.mean(0),
            "height_stderr": height.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.full(x.shape[1], np.inf),
            "radius_stderr": radius.std(0, ddof=1) / math.sqrt(n) if n > 1 else np.full(x.shape[1], np.inf)}


def backend_agreement(a: Dataset, b: Dataset) -> dict[str, Any]:
    """Compare datasets `a` and `b` of one object (see the module docstring). The settle rates
    come from each file's own counts (`n_rejected`), so pass whole files (or merged pieces), not
    a `select`ed part of one.

    Returns:
      {'object', 'sets': {'a': {backend, n, seed, slots, provenance}, 'b': ...},
       'settle': {'a': settle_rate(a), 'b': settle_rate(b), 'ratio': rate_a / rate_b, 'z': ...},
       'distributions': {name: {'bins', 'a': summary, 'b': summary, 'ks': D, 'p': p}},
       'vertices': {'height_mean_max_z', 'radius_mean_max_z', 'height_mean_max_diff',
                    'radius_mean_max_diff' (metres), 'height_mean_frac_z_above_3'}}.
    """
    from jaxtouch.sim.config import get_sim_config
    from jaxtouch.sim.severity import face_down_batch

    if a.object != b.object:
        raise JaxtouchError(f"the datasets hold different objects: {a.object!r} and {b.object!r}")
    if a.positions.shape[1:] != b.positions.shape[1:]:
        raise JaxtouchError(f"the datasets' meshes differ: {a.positions.shape[1:]} and {b.positions.shape[1:]}")
    if len(a) < 2 or len(b) < 2:
        raise JaxtouchError(f"each dataset needs at least 2 configurations (got {len(a)} and {len(b)})")
    cfg = get_sim_config(a.object)
    values = {"severity": (a.severity, b.severity), "area_ratio": (a.area_ratio, b.area_ratio),
              "face_down": (np.asarray(face_down_batch(a.positions, cfg)), np.asarray(face_down_batch(b.positions, cfg)))}
    dists = {}
    for name, (va, vb) in values.items():
        va, vb = np.asarray(va, np.float64), np.asarray(vb, np.float64)
        lo, hi = float(min(va.min(), vb.min())), float(max(va.max(), vb.max()))
        bins = np.linspace(lo, hi if hi > lo else lo + 1.0, HIST_BINS + 1)
        d, p = ks_two_sample(va, vb)
        dists[name] = {"bins": bins.tolist(), "a": _summary(va, bins), "b": _summary(vb, bins), "ks": d, "p": p}
    sa, sb = settle_rate(a), settle_rate(b)
    se = math.hypot(sa["stderr"], sb["stderr"])
    settle = {"a": sa, "b": sb, "ratio": sa["rate"] / sb["rate"] if sb["rate"] > 0 else math.inf,
              "z": (sa["rate"] - sb["rate"]) / se if se > 0 else 0.0}
    va, vb = vertex_statistics(a), vertex_statistics(b)
    out_v = {}
    for q in ("height", "radius"):
        diff = va[f"{q}_mean"] - vb[f"{q}_mean"]
        z = np.abs(diff) / np.hypot(va[f"{q}_stderr"], vb[f"{q}_stderr"])
        out_v[f"{q}_mean_max_diff"] = float(np.max(np.abs(diff)))
        out_v[f"{q}_mean_max_z"] = float(np.max(z))
        out_v[f"{q}_mean_frac_z_above_3"] = float(np.mean(z > 3.0))
    sets = {k: {"backend": d.backend, "n": len(d), "seed": int(d.seed), "slots": d.sim_params.get("slots"),
                "provenance": dict(d.provenance)} for k, d in (("a", a), ("b", b))}
    return {"object": a.object, "sets": sets, "settle": settle, "distributions": dists, "vertices": out_v}


def format_agreement(r: dict[str, Any]) -> str:
    """A plain-text side-by-side table of `backend_agreement`."""
    sa, sb = r["settle"]["a"], r["settle"]["b"]
    lines = [f"{r['object']}: a = {sa['backend']} ({r['sets']['a']['n']} configurations), "
             f"b = {sb['backend']} ({r['sets']['b']['n']} configurations)",
             f"settle rate  a {sa['rate']:.3f} +- {sa['stderr']:.3f} ({sa['accepted']}/{sa['tried']})  "
             f"b {sb['rate']:.3f} +- {sb['stderr']:.3f} ({sb['accepted']}/{sb['tried']})  "
             f"a/b {r['settle']['ratio']:.3f}  z {r['settle']['z']:+.2f}",
             f"{'':>11} {'a mean':>8} {'a median':>8} {'b mean':>8} {'b median':>8} {'KS D':>6} {'p':>6}"]
    for name, d in r["distributions"].items():
        lines.append(f"{name:>11} {d['a']['mean']:8.3f} {d['a']['quartiles'][1]:8.3f} {d['b']['mean']:8.3f} "
                     f"{d['b']['quartiles'][1]:8.3f} {d['ks']:6.3f} {d['p']:6.3f}")
    v = r["vertices"]
    lines.append(f"per vertex: mean height differs by at most {1000 * v['height_mean_max_diff']:.1f} mm "
                 f"({v['height_mean_max_z']:.1f} standard errors; {100 * v['height_mean_frac_z_above_3']:.1f} % "
                 f"of vertices above 3), mean distance from the centroid by at most "
                 f"{1000 * v['radius_mean_max_diff']:.1f} mm ({v['radius_mean_max_z']:.1f} standard errors)")
    return "\n".join(lines)


def agreement_figure(a: Dataset, b: Dataset, result: dict[str, Any] | None = None,
                     labels: tuple[str, str] | None = None):
    """Histograms (severity, area ratio, face-down) and per-vertex mean-height maps of a and b,
    each labelled by `labels` (default: its backend) and its size."""
    from matplotlib.figure import Figure

    r = result or backend_agreement(a, b)
    names = labels or (r["sets"]["a"]["backend"], r["sets"]["b"]["backend"])
    la, lb = (f"{name} (n = {r['sets'][k]['n']})" for name, k in zip(names, ("a", "b")))
    fig = Figure(figsize=(15, 3.4), layout="constrained")
    axes = fig.subplots(1, 5)
    for ax, (name, d) in zip(axes[:3], r["distributions"].items()):
        bins = np.asarray(d["bins"])
        width = np.diff(bins)
        for k, label, shift in (("a", la, 0.0), ("b", lb, 0.5)):
            h = np.asarray(d[k]["histogram"], float)
            ax.bar(bins[:-1] + shift * width, h / h.sum(), width * 0.5, align="edge", label=label)
        ax.set_title(f"{name} (KS D {d['ks']:.2f}, p {d['p']:.2f})", fontsize=9)
        ax.set_ylabel("fraction")
    axes[0].legend(fontsize=8)
    va, vb = vertex_statistics(a), vertex_statistics(b)
    spec = a.spec
    shape = tuple(spec.grid_shape)
    lo = min(va["height_mean"].min(), vb["height_mean"].min())
    hi = max(va["height_mean"].max(), vb["height_mean"].max())
    for ax, v, label in ((axes[3], va, la), (axes[4], vb, lb)):
        h = 1000 * v["height_mean"]
        if len(shape) == 2:
            im = ax.imshow(h.reshape(shape), vmin=1000 * lo, vmax=1000 * hi, cmap="viridis")
            ax.set_xticks([]), ax.set_yticks([])
        else:   # rope, soft body: mean height per vertex index
            ax.plot(h), ax.set_ylim(1000 * lo, 1000 * hi)
            ax.set_xlabel("vertex")
        ax.set_title(f"mean height per vertex, mm\n{label}", fontsize=9)
    if len(shape) == 2:
        fig.colorbar(im, ax=axes[4], shrink=0.8)
    s = r["settle"]
    fig.suptitle(f"{r['object']}: settle rate {s['a']['rate']:.2f} vs {s['b']['rate']:.2f} "
                 f"(ratio {s['ratio']:.2f}, z {s['z']:+.1f})", fontsize=10)
    return fig


def save_agreement_figure(a: Dataset, b: Dataset, path: str | os.PathLike, result: dict | None = None,
                          labels: tuple[str, str] | None = None) -> Path:
    """Write `agreement_figure` as a PNG (atomically)."""
    from jaxtouch.sim.picture import check_png, save_png

    check_png(path)   # before any drawing
    return save_png(agreement_figure(a, b, result, labels), path)
