"""Scene robustness, beyond the paper: a held-out scene family and the grid's symmetries.

Two questions a user pointing the estimator at their own robot's objects asks, answered on the
run's own models:

- **Out of distribution.** The estimator against IDW on the in-distribution test split and on a
  scene family no training configuration came from (`jaxtouch.experiments.ood`; the shipped
  held-out set is `data/<object>_edge.npz`, made by `jaxtouch simulate --family edge`).
- **Grid symmetry.** The same test configurations relabelled by every symmetry of the object's
  grid (the sheet turned over, the rope read from the other end: `jaxtouch.experiments.symmetry`);
  an estimator that does not depend on which way up the material lies keeps its error.

Both at the object's smallest budget (cloth K = 10), at the estimation experiments' sizes. The
targets below are the project's, not the paper's (the paper has no such experiment); the report
states each one as a check that can fail.

On synthetic data (the tiny preset) there are no scene families: the held-out set is a synthetic
set of another seed and the family check is off, so only the pipeline is tested.

Example:
    >>> TARGETS["cloth"]["held_out"]
    35.0
"""

from __future__ import annotations

from typing import Any

import jax

from jaxtouch.experiments.configs import stable_id

TARGETS: dict[str, dict[str, float]] = {"cloth": {"in_distribution": 40.0, "held_out": 35.0}}
"""Least % error reduction vs IDW at the object's smallest budget, per set."""

SYMMETRY_TOLERANCE = 0.10
"""The estimator's error under any grid symmetry stays within this fraction of the unrelabelled error."""

SEED_MEANING = ("evaluation seed: picks each configuration's random touch set and its touch noise; under the "
                "grid symmetries the same physical touches are relabelled")


def run_robustness(assets) -> tuple[dict, list[dict]]:
    """Held-out family and grid-symmetry errors of every object whose held-out set exists."""
    from jaxtouch.experiments.ood import ood_comparison
    from jaxtouch.experiments.symmetry import symmetry_report

    cfg = assets.config
    payload: dict[str, Any] = {"seed_meaning": SEED_MEANING, "seeds": cfg.estimation_seeds, "objects": {},
                               "targets": TARGETS, "symmetry_tolerance": SYMMETRY_TOLERANCE}
    rows: list[dict] = []
    for obj in cfg.robustness_objects:
        held_out, source = assets.held_out(obj)
        if held_out is None:
            payload["objects"][obj] = {"skipped": source}
            assets.log(f"robustness/{obj}: skipped ({source})")
            continue
        est = assets.estimator(obj)
        power, _ = assets.baselines(obj)
        key = jax.random.fold_in(jax.random.key(cfg.seed), stable_id(f"robustness/{obj}"))
        dataset = assets.dataset(obj)
        ids = assets.test_subset(obj, cfg.estimation_configs)   # the configurations every estimation table scores
        ood = ood_comparison(est, power, dataset, held_out, jax.random.fold_in(key, 0),
                             n_configs=cfg.estimation_configs, seeds=cfg.estimation_seeds,
                             batch_size=cfg.batch_size, check_families=cfg.data != "synthetic", test_ids=ids)
        budget = int(min(est.spec.budgets))
        sym = symmetry_report(est, power, dataset.test.positions[ids], jax.random.fold_in(key, 1), budget=budget,
                              seeds=cfg.estimation_seeds, batch_size=max(1, cfg.batch_size // 4))
        payload["objects"][obj] = {"held_out_source": source, "ood": ood, "symmetry": sym,
                                   "models": assets.provenance(obj)}
        for name, part in ood["sets"].items():
            for k, b in enumerate(ood["budgets"]):
                rows.append({"object": obj, "test": name, "budget": b,
                             "estimator_mm": 1000 * part["error"]["estimator"][k]["mean"],
                             "idw_mm": 1000 * part["error"]["idw"][k]["mean"],
                             "reduction_vs_idw": part["reduction"]["estimator_vs_idw"][k]["mean"]})
        for r in sym["symmetries"]:
            rows.append({"object": obj, "test": f"symmetry {r['symmetry']}", "budget": budget,
                         "estimator_mm": 1000 * r["estimator_error"], "idw_mm": 1000 * r["idw_error"],
                         "reduction_vs_idw": r["reduction_vs_idw"]})
        assets.log(f"robustness/{obj}: done")
    return payload, rows


def checks(doc: dict | None) -> list[tuple[str, bool | None]]:
    """(description, passed) of every target; passed None where it was not measured."""
    out: list[tuple[str, bool | None]] = []
    objects = (doc or {}).get("objects") or {}
    for obj, targets in TARGETS.items():
        entry = objects.get(obj) or {}
        ood = entry.get("ood")
        for name, least in targets.items():
            label = name.replace("_", "-")
            if not ood:
                out.append((f"{obj}: {label} at K = its smallest budget at least {least:g} % below IDW", None))
                continue
            k = ood["budgets"][0]
            got = ood["sets"][name]["reduction"]["estimator_vs_idw"][0]["mean"]
            out.append((f"{obj}: {label} at K = {k} at least {least:g} % below IDW (measured {got:+.1f} %)",
                        got >= least))
    for obj in ("cloth", "rope", "softbody"):
        sym = (objects.get(obj) or {}).get("symmetry")
        if sym:
            worst = sym["worst_ratio"]
            out.append((f"{obj}: error under every grid symmetry within {100 * SYMMETRY_TOLERANCE:g} % of the "
                        f"unrelabelled error (worst {worst:.3f}x)", worst <= 1.0 + SYMMETRY_TOLERANCE))
    return out


def section(doc: dict | None) -> list[str]:
    """The report's markdown lines for a robustness result (or why it is missing)."""
    from jaxtouch.experiments.ood import ood_rows

    if doc is None:
        return ["Not run in this reproduction (`jaxtouch reproduce --only robustness`).", ""]
    lines = []
    for obj, entry in doc["objects"].items():
        if "skipped" in entry:
            lines += [f"- {obj}: not measured: {entry['skipped']}.", ""]
            continue
        ood, sym = entry["ood"], entry["symmetry"]
        sets = ood["sets"]
        fams = ", ".join(sets["held_out"]["families"]) or "unknown families"
        lines += [f"### {obj}", "",
                  f"In distribution: {sets['in_distribution']['n_configs']} test configurations; held out: "
                  f"{sets['held_out']['n_configs']} configurations of {fams} ({entry['held_out_source']}); "
                  f"{ood['seeds']} seeds. Errors in mm, reduction vs IDW in %:", "",
                  "| K | in-dist estimator | IDW | vs IDW | held-out estimator | IDW | vs IDW |",
                  "|---|---|---|---|---|---|---|"]
        for b, (a, i, r, d, e, q) in ood_rows(ood):
            lines.append(f"| {b} | {a:.1f} | {i:.1f} | {r:+.1f} | {d:.1f} | {e:.1f} | {q:+.1f} |")
        shown = sym["symmetries"]
        if len(shown) > 8:   # the cube's 48: the three worst
            shown = sorted(shown, key=lambda r: -r["estimator_ratio"])[:3]
        listed = ", ".join(f"{r['symmetry']} {r['estimator_ratio']:.3f}" for r in shown)
        lines += ["", f"Grid symmetries at K = {sym['budget']} ({sym['n_configs']} test configurations x "
                  f"{sym['seeds']} seeds): the estimator's error relabelled / unrelabelled over "
                  f"{len(sym['symmetries'])} symmetries, worst {sym['worst_ratio']:.3f}x; "
                  + ("the three worst: " if shown is not sym["symmetries"] else "") + listed + ".", ""]
    lines += ["Targets (the project's, not the paper's):", ""]
    for description, passed in checks(doc):
        lines.append(f"- {description}: " + {True: "yes", False: "**no**", None: "not measured"}[passed])
    return lines + [""]
