"""REPORT.md: every number of the paper beside ours, a verdict per claim, the figures.

`write_report(results_dir)` reads the result files in `results_dir` (and nothing else),
so the report can be regenerated at any time from a finished or partial run; sections of
experiments that have not run say so. Written atomically.
"""

from __future__ import annotations

import datetime
import os
from pathlib import Path
from typing import Any

from jaxtouch.core.fileio import atomic_path
from jaxtouch.experiments import claims as claims_lib
from jaxtouch.experiments import tables, verdict
from jaxtouch.experiments.results import maybe_read

RESULT_NAMES = ("table1", "ablation", "softbody", "active_cloth", "active_rope", "active_softbody", "occlusion",
                "sensitivity", "robustness", "qualitative", "vision")
FIGURES = {
    "qualitative": ("figures/qualitative.png", "(a) The two most crumpled test cloths from 15 touches."),
    "active_budget": ("figures/active_budget.png", "(b) Error reduction over random vs touches, per policy."),
    "occlusion": ("figures/occlusion.png", "(c) Learned and oracle gain per occlusion third."),
}


def read_all(results_dir: str | os.PathLike) -> dict[str, dict | None]:
    return {name: maybe_read(results_dir, name) for name in RESULT_NAMES}


def _claim_block(claim: verdict.Claim) -> str:
    lines = [f"**{claim.statement}** — verdict: **{claim.verdict}**", ""]
    if claim.cells:
        rows = []
        for c in claim.cells:
            paper = (f"{c.paper[0]:+.1f}" if c.paper[0] == c.paper[1] else f"{c.paper[0]:+.1f} to {c.paper[1]:+.1f}")
            ours = "—" if not c.measured else (f"{c.ours:+.1f} ± {c.std:.1f} ({c.seeds} seeds)" if c.seeds > 1
                                                 else f"{c.ours:+.1f} (1 seed, no spread)")
            if c.agrees is None:
                agrees = "not measured"
            else:
                agrees = "within spread" if c.agrees else f"**differs** by {c.distance:.1f}"
            rows.append([c.label, paper, ours, agrees])
        lines += [tables.markdown_table(["number", "paper", "ours", "agreement"], rows), ""]
    for check in claim.checks:
        mark = {True: "yes", False: "**no**", None: "not measured"}[check.passed]
        lines.append(f"- {check.description}: {mark}")
    if claim.note:
        lines.append(f"- Note: {claim.note}")
    return "\n".join(lines) + "\n"


def _oracle_note(doc: dict | None) -> list[str]:
    """What a CPU preset's oracle leaves out (sampled candidates, fewer noise draws), or nothing."""
    from jaxtouch.active.oracle import DEFAULT_DRAWS

    doc = doc or {}
    k = doc.get("oracle_candidates_per_step")
    d = (doc.get("oracle") or {}).get("draws")
    cuts = []
    if k:
        cuts.append(f"scores {k} random untouched candidates per step instead of all")
    if d is not None and d != DEFAULT_DRAWS:
        cuts.append(f"expects over {d} noise draw{'s' if d != 1 else ''} instead of {DEFAULT_DRAWS}")
    if not cuts:
        return []
    return [f"Oracle of this preset: {' and '.join(cuts)} (a CPU-sized lower bound on the full EER oracle's "
            f"gain; the paper preset scores all candidates over {DEFAULT_DRAWS} draws).", ""]


def _mm(stat: dict | None) -> str:
    """A stat in metres shown in mm, unsigned."""
    if stat is None or stat.get("mean") is None:
        return tables.fmt_stat(None)
    scaled = {**stat, "mean": stat["mean"] * 1000.0, "std": (stat.get("std") or 0.0) * 1000.0}
    return tables.fmt_stat(scaled, signed=False)


def _vision_errors(vd: dict) -> list[str]:
    """Occluded-vertex error (mm) per policy and budget, beside the touch-only estimator."""
    pol = vd.get("policies") or {}
    names = [p for p in ("random", "learned", "oracle") if p in pol]
    header = ["K"] + [f"vision+touch, {p}" for p in names] + (["touch only, random"] if vd.get("touch_only") else [])
    rows = []
    for j, k in enumerate(vd["budgets"]):
        cells = [_mm(pol[p]["occluded_error"][j]) for p in names]
        if vd.get("touch_only"):
            cells.append(_mm(vd["touch_only"]["occluded_error"][j]))
        rows.append([str(k)] + cells)
    sizes = ", ".join(f"{p} {pol[p]['n_configs']} configurations x {pol[p]['seeds']} seeds" for p in names)
    model = (vd.get("models") or {}).get("vision") or {}
    vision_only = (vd.get("vision_only") or {}).get("occluded_error")
    lines = ["Occluded vertices' mean error (mm; mean ± std over seeds):", "",
             tables.markdown_table(header, rows), "",
             f"Sizes: {sizes}; {vd.get('points', '?')} depth points per frame; vision+touch ensemble of "
             f"{model.get('members', '?')} members, {model.get('steps', '?')} steps, width {model.get('width', '?')}."]
    if vision_only:
        lines[-1] += f" Vision alone (no touch): {_mm(vision_only)} mm."
    side = vd.get("side_by_side")
    if side:
        rows = [[str(k), _mm(side["depth_only"]), _mm(side["touch_only"][j]), _mm(side["depth_touch"][j])]
                for j, k in enumerate(vd["budgets"])]
        lines += ["", "Occluded vertices' error (mm), depth only (scored after the best of the sheet's grid "
                  "symmetries: depth points cannot fix which vertex is which), touch only and depth+touch "
                  "(random touches):", "",
                  tables.markdown_table(["K", "depth only (aligned)", "touch only", "depth + touch"], rows),
                  "", f"Learned policy: {vd.get('learned_policy', '?')}; vision+touch registration: "
                  f"{vd.get('registration', 'none')}."]
    return lines + [""]


def _policy_seconds(entry: dict) -> float:
    """Compute seconds of a policy's rollouts: the summed time of its cached chunks where they
    recorded it (a run assembled from chunks, possibly made elsewhere, takes no time itself),
    else the time the result recorded."""
    made = (entry.get("rollouts") or {}).get("seconds")
    return float(entry.get("seconds") or 0.0) if made is None else float(made)


def _seconds(results: dict[str, dict | None]) -> list[list[str]]:
    rows = []
    for name, doc in results.items():
        if doc is None:
            continue
        secs = doc.get("seconds")
        rows.append([name, doc.get("preset", "?"), doc.get("machine", "?"), "—" if secs is None else f"{secs:.0f}"])
        # Rollouts cached in chunks may have run elsewhere (a run split across machines):
        # one row per policy with where its chunks were computed and their compute time.
        for policy, entry in (doc.get("policies") or {}).items():
            made = entry.get("rollouts") if isinstance(entry, dict) else None
            if made and made.get("machines"):
                secs = made.get("seconds")
                rows.append([f"{name}: {policy} rollouts", doc.get("preset", "?"), "; ".join(made["machines"]),
                             "—" if secs is None else f"{secs:.0f}"])
    return rows


def training_times(results_dir: str | os.PathLike) -> list[list[str]]:
    """Wall time of every model trained by this run (from its checkpoint's config.json).

    An acquisition's is the sum of its rounds' seconds (`history.seconds`): its `wall_time_s` is
    that of the last call only when the training resumed from a state in several calls."""
    import json

    rows = []
    for config in sorted(Path(results_dir).glob("checkpoints/*/*/config.json")):
        try:
            doc = json.loads(config.read_text())
        except (OSError, json.JSONDecodeError):
            continue
        wall = (doc.get("metadata") or {}).get("wall_time_s", doc.get("wall_time_s"))
        rounds = (doc.get("history") or {}).get("seconds")
        if isinstance(rounds, list) and rounds:
            wall = sum(float(x) for x in rounds)
        if wall is not None:
            device = (doc.get("metadata") or {}).get("device") or doc.get("device") or "?"
            rows.append([f"train {config.parent.parent.name}/{config.parent.name}", "", device, f"{float(wall):.0f}"])
    return rows


def render(results: dict[str, dict | None], run_info: dict[str, Any] | None = None) -> str:
    """The report's markdown from result documents."""
    run_info = run_info or {}
    all_claims = claims_lib.build_claims(results)
    by_section: dict[str, list] = {}
    for c in all_claims:
        by_section.setdefault(c.section, []).append(c)
    counts = {v: sum(c.verdict == v for c in all_claims)
              for v in (verdict.HOLDS, verdict.PARTLY, verdict.FAILS, verdict.UNMEASURED)}
    presets = sorted({d.get("preset") for d in results.values() if d})
    out = [
        "# jaxtouch: reproduction of the paper's tables and figures",
        "",
        f"Preset: **{', '.join(presets) or 'none'}**. Generated {datetime.datetime.now(datetime.timezone.utc):%Y-%m-%d %H:%M UTC}"
        f" by `{run_info.get('command', 'jaxtouch reproduce')}`"
        + (f" on {run_info['machine']}" if run_info.get("machine") else "") + ".",
        "Every number below is read from the result files in this directory; only the paper's reference numbers "
        "(`jaxtouch/experiments/paper.py`) are typed in.",
        "",
        f"Claims: {counts[verdict.HOLDS]} hold, {counts[verdict.PARTLY]} partly, {counts[verdict.FAILS]} do not hold, "
        f"{counts[verdict.UNMEASURED]} not measured.",
        "",
        "## Verdict rule",
        "",
        f"- A number **agrees** with the paper when our mean over seeds lies within {verdict.SPREAD_FACTOR:g} std "
        "(sample std over our seeds) of the paper's value, or of the paper's range where it gives one. "
        "With a single seed there is no spread and only an exact match agrees.",
        "- A claim **holds** when every number agrees and every direction/ordering check of the claim passes; "
        "it **does not hold** when none of its checks pass (or, without checks, no number agrees); "
        "otherwise it holds **partly**.",
        "- † in a table: ours differs from the paper by more than the seeds' spread (as above).",
        "",
        "## Summary",
        "",
        tables.markdown_table(["claim", "verdict", "numbers differing beyond the spread; checks that fail"], [
            [c.title or c.statement, c.verdict,
             "; ".join(filter(None, [", ".join(x.label for x in c.differing_cells),
                                     ", ".join(f"fails: {k.description}" for k in c.checks if k.passed is False)]))
             or "none"] for c in all_claims]),
        "",
        "## What a seed is",
        "",
    ]
    for name in ("table1", "ablation", "softbody", "active_cloth", "active_rope", "active_softbody", "occlusion",
                 "sensitivity"):
        doc = results.get(name)
        if doc and doc.get("seed_meaning"):
            out.append(f"- `{name}`: {doc['seed_meaning'].rstrip('.')}.")
    out += ["- Every model (ensembles, baselines, acquisition) is trained once (its path, size and training seed "
            "are under `models` in each result file); the std is over evaluation seeds, so it does not include "
            "the spread between training runs.", ""]

    t1, ab, sb = results.get("table1"), results.get("ablation"), results.get("softbody")
    out += ["## Table I: estimator vs GPIS and IDW (random touch sets)", "", tables.table1(t1), ""]
    if t1:
        out += [tables.gpis_note(t1), ""]
        for obj in t1["objects"]:
            n = t1["objects"][obj]["n_configs"]
            out += [f"Absolute errors, {obj} ({n} test configs x {t1['seeds']} seeds):", "",
                    tables.errors_table(t1, obj, tables.baseline_names(t1)), ""]
    out += [_claim_block(c) for c in by_section.get("Table I", [])]
    out += ["## Ablation: cross-attention vs global pool (cloth)", "", tables.ablation(ab), ""]
    out += [_claim_block(c) for c in by_section.get("Ablation", [])]
    out += ["## Soft body: estimator vs GPIS", "", tables.softbody(sb), ""]
    if sb:
        out += [tables.gpis_note(sb), ""]
        if tables.implicit_gpis(sb):
            out += [f"Absolute errors, softbody ({sb['objects']['softbody']['n_configs']} test configs x "
                    f"{sb['seeds']} seeds):", "", tables.errors_table(sb, "softbody", tables.baseline_names(sb)), ""]
    out += [_claim_block(c) for c in by_section.get("Soft body", [])]
    ac = results.get("active_cloth")
    out += ["## Table II: active sensing on cloth (% error reduction vs random)", "", tables.table2(ac), ""]
    if ac:
        out += ["Evaluated on " + ", ".join(f"{p}: {d['n_configs']} configs x {d['seeds']} seeds "
                                            f"({_policy_seconds(d):.0f} s of rollouts)"
                                            for p, d in ac["policies"].items()) + ".", ""]
    out += _oracle_note(ac)
    out += [_claim_block(c) for c in by_section.get("Table II", [])]
    out += ["## Active sensing on rope and soft body", ""]
    for obj in ("rope", "softbody"):
        out += [f"### {obj}", "", tables.active(results.get(f"active_{obj}"), obj), ""]
        out += _oracle_note(results.get(f"active_{obj}"))
    out += [_claim_block(c) for c in by_section.get("Active sensing: rope and soft body", [])]
    oc = results.get("occlusion")
    out += ["## Occlusion: gain over random per severity third", ""]
    for obj in ("cloth", "rope"):
        out += [f"### {obj}", "", tables.occlusion(oc, obj), ""]
    out += [_claim_block(c) for c in by_section.get("Occlusion", [])]
    from jaxtouch.experiments import sensitivity

    out += ["## Sensitivity: initial touches and touch noise", "",
            "Table II's policies rerun with 3 or 5 initial random touches and touch noise sigma at 1 % or 2 % of "
            "each object's extent (the paper's regime: the object's own initial touches, sigma = 20 mm). The models "
            "are those of Table II; only the rollouts change.", "", sensitivity.table(results.get("sensitivity")), ""]
    out += _oracle_note(results.get("active_cloth") if results.get("sensitivity") else None)
    from jaxtouch.experiments import robustness

    out += ["## Scene robustness: a held-out scene family and the grid's symmetries (not in the paper)", "",
            "The estimator against IDW on a scene family no training configuration came from, beside the "
            "in-distribution test split, and its error when the grid is relabelled by each of its symmetries "
            "(`jaxtouch.experiments.robustness`).", ""] + robustness.section(results.get("robustness"))
    out += ["## Vision available", ""]
    if results.get("vision") is None:
        out += ["Not run in this reproduction: `vision.json` is written by the vision experiment "
                "(`jaxtouch reproduce --only vision`, or `python experiments/vision.py`) into this directory; "
                "rerun `jaxtouch reproduce --only report` afterwards and this section fills in.", ""]
    else:
        vd = results["vision"]
        rows = [[str(k)] + [tables.fmt_stat(((vd.get("reduction_vs_random") or {}).get(p) or [None] * len(vd["budgets"]))[j])
                            for p in ("learned", "oracle")] for j, k in enumerate(vd["budgets"])]
        out += ["% reduction of the occluded vertices' error vs random placement, with the depth camera "
                "and the vision+touch estimator:", "",
                tables.markdown_table(["K", "learned", "oracle"], rows), ""]
        out += _vision_errors(vd)
        out += _oracle_note(vd)
    out += [_claim_block(c) for c in by_section.get("Vision available", [])]
    out += ["## Figures", ""]
    drawn = run_info.get("figures")          # None: rendered without a directory, embed all
    for key, (rel, caption) in FIGURES.items():
        if drawn is None or key in drawn:
            out += [f"![{caption}]({rel})", "", caption, ""]
        else:
            out += [f"{caption} Not drawn in this directory: `jaxtouch reproduce --only figures` draws it "
                    "from the result files.", ""]
    qd = results.get("qualitative")
    if qd:
        errs = "; ".join(f"config {i}: random {r * 1000:.1f} mm, learned {l * 1000:.1f} mm" for i, r, l in zip(
            qd["test_ids"], qd["policies"]["random"]["final_error"], qd["policies"]["learned"]["final_error"]))
        out += [f"Figure (a) errors after {qd['touches']} touches: {errs}.", ""]
    out += ["## Run time", "", tables.markdown_table(["result", "preset", "machine", "seconds"],
                                                   run_info.get("training_rows", []) + _seconds(results)), ""]
    if run_info.get("wall_s") is not None:
        out += [f"This invocation's wall time: {run_info['wall_s']:.0f} s.", ""]
    return "\n".join(out)


def write_report(results_dir: str | os.PathLike, run_info: dict[str, Any] | None = None) -> Path:
    """Render REPORT.md from the results in `results_dir`, atomically; returns its path."""
    path = Path(results_dir) / "REPORT.md"
    run_info = {**(run_info or {}), "training_rows": training_times(results_dir),
                "figures": [key for key, (rel, _) in FIGURES.items() if (Path(results_dir) / rel).is_file()]}
    text = render(read_all(results_dir), run_info)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path
