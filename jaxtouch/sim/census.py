"""How each scene family behaves: settle rate, cost, severity and which way up things land.

`family_census(object, families, n)` simulates n configurations of each family on its own (a
dataset per family) and reports, per family, the settle rate (accepted worlds over worlds tried),
the rejections by reason, wall time and settled worlds per second, the severity and area ratio,
and the face-down measure of `severity.face_down_fraction`. `experiments/scene_census.py`
runs it and draws each family's picture (`picture.save_dataset_picture`).
"""

from __future__ import annotations

import time

import numpy as np

from jaxtouch.sim.config import SimConfig, get_sim_config


def family_census(object_name: str, families=None, n: int = 8, seed: int = 0, *, backend: str = "c",
                  workers: int | None = None, config: SimConfig | None = None, on_row=None):
    """Per-family statistics and datasets.

    Args:
      object_name: 'rope', 'cloth' or 'softbody'.
      families: family names (default: the config's training mixture plus its held-out families).
      n: configurations per family.
      seed: the dataset seed of every family's run.
      backend, workers: as for `simulate`.
      config: the simulation config (default: the object's preset).
      on_row: optional callable(row) told each family's row as soon as it is done.

    Returns:
      (rows, datasets): one dict per family (see the module docstring; times in seconds,
      measured on this machine) and {family: Dataset}.
    """
    from jaxtouch.sim.agreement import settle_rate
    from jaxtouch.sim.core import simulate
    from jaxtouch.sim.severity import face_down_batch

    cfg = config or get_sim_config(object_name)
    if families is None:
        families = tuple(name for name, _ in cfg.families) + tuple(cfg.heldout_families)
    rows, datasets = [], {}
    for family in families:
        t0 = time.perf_counter()
        ds = simulate(object_name, n, seed, backend, workers=workers, config=cfg, families=(family,))
        seconds = time.perf_counter() - t0
        down = np.asarray(face_down_batch(ds.positions, cfg))
        settle = settle_rate(ds)          # the dataset records the run's rejections
        rows.append({
            "object": object_name, "family": family, "held_out": family in cfg.heldout_families,
            "n": len(ds), "tried": settle["tried"], "settle_rate": settle["rate"],
            "rejected_by_reason": settle["rejected_by_reason"], "seconds": round(seconds, 2),
            "settled_per_second": len(ds) / seconds,
            "mean_settle_time": ds.sim_params["mean_settle_time"],
            "face_down_mean": float(down.mean()), "face_down_majority": float(np.mean(down > 0.5)),
            "severity_mean": float(ds.severity.mean()), "severity_max": float(ds.severity.max()),
            "area_ratio_mean": float(ds.area_ratio.mean()),
        })
        datasets[family] = ds
        if on_row is not None:
            on_row(rows[-1])
    return rows, datasets


def format_census(rows) -> str:
    """A plain-text table of `family_census` rows."""
    out = [f"{'object':>8} {'family':>6} {'held':>4} {'n':>3} {'tried':>5} {'settle':>6} {'s':>7} {'/s':>6} "
           f"{'down':>5} {'down>.5':>7} {'sev':>5} {'area':>5}  rejected"]
    for r in rows:
        out.append(f"{r['object']:>8} {r['family']:>6} {'yes' if r['held_out'] else '':>4} {r['n']:3d} {r['tried']:5d} "
                   f"{r['settle_rate']:6.2f} {r['seconds']:7.1f} {r['settled_per_second']:6.3f} "
                   f"{r['face_down_mean']:5.2f} {r['face_down_majority']:7.2f} {r['severity_mean']:5.2f} "
                   f"{r['area_ratio_mean']:5.2f}  {r['rejected_by_reason']}")
    return "\n".join(out)
