"""Every claim of the paper as a `Claim`: the paper's numbers (from `paper.py`) beside ours.

`build_claims(results)` reads the experiments' JSON documents (as loaded by
`results.read_result`) and nothing else; a missing result gives claims whose verdict is
'not measured'. The verdict rule is in `verdict.py`.
"""

from __future__ import annotations

from typing import Any, Mapping

from jaxtouch.core.objects import get_object
from jaxtouch.experiments import paper
from jaxtouch.experiments.verdict import SPREAD_FACTOR, Cell, Check, Claim, all_of

Results = Mapping[str, dict | None]
"""Result documents keyed by experiment name ('table1', 'active_cloth', ...); None if absent."""


def _stat(doc: dict | None, *path) -> dict | None:
    node: Any = doc
    for key in path:
        if node is None:
            return None
        if isinstance(node, list):
            node = node[key] if isinstance(key, int) and key < len(node) else None
        else:
            node = node.get(key) if isinstance(node, dict) else None
    return node if isinstance(node, dict) and "mean" in node else None


def _cell(label: str, paper_value, stat: dict | None) -> Cell:
    lo, hi = (paper_value, paper_value) if isinstance(paper_value, (int, float)) else paper_value
    if stat is None or stat.get("mean") is None:
        return Cell(label, (float(lo), float(hi)), None, None, 0)
    return Cell(label, (float(lo), float(hi)), float(stat["mean"]), float(stat["std"] or 0.0), len(stat.get("per_seed", [])))


def _mean(stat: dict | None) -> float | None:
    return None if stat is None or stat.get("mean") is None else float(stat["mean"])


def _gt(a: float | None, b: float | None) -> bool | None:
    return None if a is None or b is None else a > b


def _index(budgets, budget: int) -> int | None:
    return budgets.index(budget) if isinstance(budgets, list) and budget in budgets else None


def implicit_gpis(doc: dict | None) -> bool:
    """True when an estimation result's 'gpis' is the implicit surface (`baselines.gpis`).

    Such files describe their baselines under `baselines` and name the GP over the grid
    'gp_grid'; in files without it (written before the implicit surface existed) 'gpis' is
    the GP over the grid, given correspondences.
    """
    return "gp_grid" in ((doc or {}).get("baselines") or {})


def gp_policy(doc: dict | None) -> str:
    """The GP active baseline (after Yi 2016) of an active-sensing result: 'gpis' (the GPIS's
    predictive variance) where it was run, else 'gp' (the GP over the grid's variance)."""
    node = doc or {}
    return "gpis" if "gpis" in (node.get("reduction_vs_random") or {}) or "gpis" in (node.get("policies") or {}) else "gp"


def estimation_stat(doc, obj: str, comparison: str, budget: int) -> dict | None:
    """Our % reduction of `comparison` (e.g. 'estimator_vs_gpis') on `obj` at `budget`."""
    node = ((doc or {}).get("objects") or {}).get(obj) or {}
    i = _index(node.get("budgets"), budget)
    return None if i is None else _stat(node, "reduction", comparison, i)


def active_stat(doc, policy: str, budget: int) -> dict | None:
    """Our % reduction of `policy` vs random at `budget` in an active-sensing result."""
    i = _index((doc or {}).get("budgets"), budget)
    return None if i is None else _stat(doc, "reduction_vs_random", policy, i)


def table1_claims(results: Results) -> list[Claim]:
    doc = results.get("table1")
    claims = []
    for obj, refs in paper.TABLE1.items():
        for ref, values in refs.items():
            cells = tuple(_cell(f"{obj} K={k} vs {ref.upper()}", v, estimation_stat(doc, obj, f"estimator_vs_{ref}", k))
                          for k, v in values.items())
            checks = (Check(f"the estimator beats {ref.upper()} at every budget",
                            all_of(_gt(c.ours, 0.0) for c in cells)),)
            if ref == "gpis" and implicit_gpis(doc):
                checks += (margin_check(doc, obj, tuple(values)),)
            claims.append(Claim(
                id=f"table1-{obj}-{ref}", section="Table I", title=f"Table I: {obj} vs {ref.upper()}",
                statement=f"Table I, {obj}: the estimator's error reduction vs {ref.upper()} at random touch sets "
                          f"({', '.join(f'K={k}: {v:+.1f}%' for k, v in values.items())}).",
                cells=cells, checks=checks))
    return claims


def margin_check(doc, obj: str, budgets) -> Check:
    """Table I's 'the margin against GPIS is as large as against IDW': at every budget the
    estimator's reduction vs GPIS is at least its reduction vs IDW, i.e. the GPIS is no better than
    IDW (IDW's % error reduction vs GPIS, `idw_vs_gpis`, is >= 0 within SPREAD_FACTOR std).
    The paper's numbers pass at every budget (its GPIS is 1.04 to 1.87x its IDW's error)."""
    def at(k):
        s = estimation_stat(doc, obj, "idw_vs_gpis", k)
        if s is None:
            g, i = (_mean(estimation_stat(doc, obj, f"estimator_vs_{r}", k)) for r in ("gpis", "idw"))
            return None if g is None or i is None else g >= i
        tol = SPREAD_FACTOR * float(s.get("std") or 0.0) if len(s.get("per_seed", [])) > 1 else 0.0
        return float(s["mean"]) >= -tol

    return Check(f"{obj}: the margin vs GPIS is as large as vs IDW at every budget (GPIS no better than IDW, "
                 f"within {SPREAD_FACTOR:g} std)", all_of(at(k) for k in budgets))


def ablation_claims(results: Results) -> list[Claim]:
    doc = results.get("ablation")
    budgets = get_object("cloth").budgets
    stats = [estimation_stat(doc, "cloth", "xattn_vs_deepsets", k) for k in budgets]
    lo, hi = paper.ABLATION_MARGIN_RANGE
    cells = (_cell(f"cloth K={budgets[0]} margin", lo, stats[0]), _cell(f"cloth K={budgets[-1]} margin", hi, stats[-1]))
    means = [_mean(s) for s in stats]
    checks = (
        Check("cross-attention beats the global pool at every budget", all_of(_gt(m, 0.0) for m in means)),
        Check("the margin at the largest budget exceeds the margin at the smallest", _gt(means[-1], means[0])),
    )
    return [Claim(
        id="ablation-cloth", section="Ablation", title="Ablation: cross-attention beats global pool, margin grows",
        statement=f"Cloth: cross-attention beats the global-pool encoder at every budget, the margin growing with "
                  f"budget from +{lo}% to +{hi}%.",
        cells=cells, checks=checks,
        note="Margins at the intermediate budgets are in the ablation table; the paper gives only the endpoints.")]


def softbody_claims(results: Results) -> list[Claim]:
    doc = results.get("softbody")
    budgets = get_object("softbody").budgets
    rng = paper.SOFTBODY_VS_GPIS_RANGE
    cells = tuple(_cell(f"softbody K={k} vs GPIS", rng, estimation_stat(doc, "softbody", "estimator_vs_gpis", k))
                  for k in budgets)
    return [Claim(
        id="softbody-gpis", section="Soft body", title="Soft body: +71 to +80% vs GPIS",
        statement=f"Soft body (query grid 6 x 6 x 6 the only change): +{rng[0]:.0f}% to +{rng[1]:.0f}% error "
                  f"reduction vs GPIS.",
        cells=cells,
        checks=(Check("the estimator beats GPIS at every budget", all_of(_gt(c.ours, 0.0) for c in cells)),
                softbody_margin_check(doc, results.get("table1"))))]


def softbody_margin_check(soft: dict | None, table1: dict | None) -> Check:
    """The soft body's 'margin matches cloth and rope': its reduction vs GPIS at every budget lies
    within the range of cloth's and rope's Table I reductions vs GPIS (over their budgets),
    widened by SPREAD_FACTOR times the soft-body std. Not measured when either result is missing
    or the two name different baselines 'gpis' (see `implicit_gpis`)."""
    description = ("the soft-body margin vs GPIS matches cloth's and rope's (inside their Table I range vs GPIS, "
                   f"within {SPREAD_FACTOR:g} std)")
    if soft is None or table1 is None or implicit_gpis(soft) != implicit_gpis(table1):
        return Check(description, None)
    others = [_mean(estimation_stat(table1, obj, "estimator_vs_gpis", k))
              for obj in ("cloth", "rope") for k in get_object(obj).budgets]
    if any(v is None for v in others):
        return Check(description, None)
    lo, hi = min(others), max(others)

    def inside(k):
        s = estimation_stat(soft, "softbody", "estimator_vs_gpis", k)
        if s is None:
            return None
        tol = SPREAD_FACTOR * float(s.get("std") or 0.0) if len(s.get("per_seed", [])) > 1 else 0.0
        return lo - tol <= float(s["mean"]) <= hi + tol

    return Check(f"{description}: cloth and rope span {lo:+.1f} to {hi:+.1f}",
                 all_of(inside(k) for k in get_object("softbody").budgets))


def table2_claims(results: Results) -> list[Claim]:
    doc = results.get("active_cloth")
    budgets = get_object("cloth").budgets
    # The paper's GP column is read from our GP active baseline (the GPIS's where it was run).
    red = {p: [active_stat(doc, gp_policy(doc) if p == "gp" else p, k) for k in budgets] for p in paper.TABLE2}
    m = {p: [_mean(s) for s in v] for p, v in red.items()}
    cells = tuple(_cell(f"{paper.POLICY_NAMES[p]} K={k}", paper.TABLE2[p][k], red[p][i])
                  for p in paper.TABLE2 for i, k in enumerate(budgets))
    ordering = (
        Check("the oracle beats every deployable policy at every budget",
              all_of(_gt(m["oracle"][i], m[p][i]) for i in range(len(budgets)) for p in ("variance", "gp", "learned"))),
        Check("the learned policy beats random at every budget", all_of(_gt(x, 0.0) for x in m["learned"])),
    )
    claims = [Claim(id="table2-cloth", section="Table II", title="Table II: cloth, every policy and budget",
                    statement="Table II: active sensing on cloth, % error reduction vs random touching.",
                    cells=cells, checks=ordering)]

    lo, hi = paper.LEARNED_RANGE_CLOTH
    sparse = range(2)
    gap = [None if a is None or b is None else a - b for a, b in zip(m["learned"], m["gp"])]
    claims.append(Claim(
        id="learned-vs-gp", section="Table II", title="Learned +5.6 to +7.0%, beats GP when sparse",
        statement=f"Learned: +{lo} to +{hi}% over random across budgets, beating GP at sparse budgets; GP catches up "
                  f"only at the largest budget.",
        cells=tuple(_cell(f"learned K={k}", (lo, hi), red["learned"][i]) for i, k in enumerate(budgets)),
        checks=(
            Check(f"learned beats GP at the sparse budgets K={budgets[0]}, {budgets[1]}",
                  all_of(_gt(m["learned"][i], m["gp"][i]) for i in sparse)),
            Check("the learned-minus-GP gap is smallest at the largest budget",
                  None if any(g is None for g in gap) else gap[-1] == min(gap)),
        )))
    claims.append(Claim(
        id="variance-falls", section="Table II", title="Ensemble variance falls below random",
        statement="Ensemble variance falls below random as the budget grows (it keeps touching persistently "
                  "uncertain outliers).",
        cells=tuple(_cell(f"ensemble variance K={k}", paper.TABLE2["variance"][k], red["variance"][i])
                    for i, k in enumerate(budgets) if k in (budgets[0], budgets[-1])),
        checks=(
            Check(f"ensemble variance is below random at K={budgets[-1]}", _gt(0.0, m["variance"][-1])),
            Check(f"its reduction at K={budgets[-1]} is lower than at K={budgets[0]}",
                  _gt(m["variance"][0], m["variance"][-1])),
        )))
    lo, hi = paper.ORACLE_HEADROOM_CLOTH
    claims.append(Claim(
        id="oracle-headroom", section="Table II", title="Oracle headroom +14 to +21%",
        statement=f"Oracle headroom +{lo:.0f} to +{hi:.0f}% over random.",
        cells=tuple(_cell(f"oracle K={k}", (lo, hi), red["oracle"][i]) for i, k in enumerate(budgets)),
        checks=(Check("the oracle beats random at every budget", all_of(_gt(x, 0.0) for x in m["oracle"])),)))
    return claims


def structure_checks(doc, obj: str) -> tuple[Check, ...]:
    """'The same structure' as cloth, every direction the cloth claims state: oracle > learned >
    random at every budget, learned beats the GP baseline at the two sparsest budgets, and
    ensemble variance losing ground as the budget grows and falling below random at the largest."""
    budgets = get_object(obj).budgets
    gp = gp_policy(doc)
    m = {p: [_mean(active_stat(doc, p, k)) for k in budgets] for p in ("variance", "learned", "oracle", gp)}
    return (
        Check(f"{obj}: the oracle beats the learned policy at every budget",
              all_of(_gt(o, l) for o, l in zip(m["oracle"], m["learned"]))),
        Check(f"{obj}: the learned policy beats random at every budget", all_of(_gt(x, 0.0) for x in m["learned"])),
        Check(f"{obj}: learned beats GP ({'GPIS' if gp == 'gpis' else 'over the grid'}) at the sparse budgets "
              f"K={budgets[0]}, {budgets[1]}", all_of(_gt(m["learned"][i], m[gp][i]) for i in range(2))),
        Check(f"{obj}: ensemble variance's reduction is lower at K={budgets[-1]} than at K={budgets[0]}",
              _gt(m["variance"][0], m["variance"][-1])),
        Check(f"{obj}: ensemble variance is below random at K={budgets[-1]}", _gt(0.0, m["variance"][-1])),
    )


def structure_claims(results: Results) -> list[Claim]:
    rope, soft = results.get("active_rope"), results.get("active_softbody")
    budgets = get_object("softbody").budgets
    rng = paper.SOFTBODY_LEARNED_SPARSE
    return [
        Claim(id="rope-structure", section="Active sensing: rope and soft body", title="Rope: same structure",
              statement="Rope shows the same structure as cloth.", checks=structure_checks(rope, "rope")),
        Claim(id="softbody-structure", section="Active sensing: rope and soft body", title="Soft body: same structure, +17 to +18% sparse",
              statement=f"Soft body shows the same structure; +{rng[0]:.0f} to +{rng[1]:.0f}% over random at sparse "
                        f"budgets.",
              cells=tuple(_cell(f"softbody learned K={k}", rng, active_stat(soft, "learned", k)) for k in budgets[:2]),
              checks=structure_checks(soft, "softbody"),
              note="The +17 to +18% is the learned acquisition's gain over random (the paper's sentence is about "
                   "the learned policy); compared at the two smallest budgets."),
    ]


def occlusion_claims(results: Results) -> list[Claim]:
    doc = results.get("occlusion")
    claims = []
    for obj in ("cloth", "rope"):
        g = {p: [_stat(doc, "objects", obj, "gain", p, t) for t in range(3)] for p in ("learned", "oracle")}
        m = {p: [_mean(s) for s in v] for p, v in g.items()}
        checks = tuple(Check(f"{obj}: {p}'s gain on the most-occluded third exceeds its gain on the least-occluded",
                             _gt(m[p][2], m[p][0])) for p in ("learned", "oracle"))
        if obj == "cloth":
            cells = tuple(_cell(f"cloth {p} {third} third", paper.OCCLUSION_CLOTH[p][j], g[p][t])
                          for p in ("learned", "oracle") for j, (t, third) in enumerate(((0, "least"), (2, "most"))))
            statement = (f"Occlusion (cloth test set in thirds by crumple severity): learned "
                         f"+{paper.OCCLUSION_CLOTH['learned'][0]}% on the least-occluded third to "
                         f"+{paper.OCCLUSION_CLOTH['learned'][1]}% on the most-occluded; oracle "
                         f"+{paper.OCCLUSION_CLOTH['oracle'][0]}% to +{paper.OCCLUSION_CLOTH['oracle'][1]}%.")
        else:
            cells, statement = (), "Same trend on rope."
        claims.append(Claim(id=f"occlusion-{obj}", section="Occlusion", title=f"Occlusion: {obj} gains grow with severity", statement=statement, cells=cells,
                            checks=checks,
                            note="Gain = % error reduction vs random on the configurations of that third, averaged "
                                 "over the object's budgets (the paper does not say at which budget)."))
    return claims


def vision_claims(results: Results) -> list[Claim]:
    """The vision claim, read from `vision.json` (written by the vision experiment).

    Expected layout of vision.json: {"gain_vs_random": {"learned": stat, "oracle": stat}}
    with stat = {"mean", "std", "per_seed"}: % reduction of the occluded vertices' error
    against random touch placement, with vision available.
    """
    doc = results.get("vision")
    lo, hi = paper.VISION_ACTIVE_GAIN_RANGE
    learned, oracle = _stat(doc, "gain_vs_random", "learned"), _stat(doc, "gain_vs_random", "oracle")
    return [Claim(
        id="vision", section="Vision available", title="Vision available: active touch gains only 4 to 6%",
        statement=f"With a noisy depth camera and a learned shape prior, active touch lowers occluded-region error "
                  f"by only about {lo:.0f} to {hi:.0f}%, and random and oracle placement perform almost the same.",
        cells=(_cell("learned vs random, occluded vertices", (lo, hi), learned),),
        checks=(Check("oracle placement is within the learned policy's gain band of random "
                      f"(|oracle gain| <= {hi:.0f}%)", None if _mean(oracle) is None else abs(_mean(oracle)) <= hi),),
        note="" if doc is not None else "Not run in this reproduction: the vision experiment "
                                        "(`--only vision`) writes vision.json.")]


def build_claims(results: Results) -> list[Claim]:
    """Every claim of SPEC.md's 'Results to reproduce', in the paper's order."""
    return (table1_claims(results) + ablation_claims(results) + softbody_claims(results)
            + table2_claims(results) + structure_claims(results) + occlusion_claims(results)
            + vision_claims(results))
