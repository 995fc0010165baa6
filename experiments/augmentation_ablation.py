"""What symmetry augmentation and the scene families each buy: a 2 x 2 of training runs.

    python experiments/augmentation_ablation.py --object cloth --old-data old_cloth.npz \\
        --work /tmp/aug --out results/augmentation/cloth.json            # defaults: a GPU
    python experiments/augmentation_ablation.py --object cloth --old-data old_cloth.npz \\
        --steps 500 --members 2 --work /tmp/aug --out aug_cpu.json      # a reduced size for a CPU

Trains one estimator per cell, {the drop-only set (--old-data), the scene-family set (--data,
default the shipped one)} x {augmentation off, on}, with the same architecture, schedule and
seed, into --work (a cell whose checkpoint is there is not trained again; an interrupted one
resumes). Each model is then scored on both sets' test splits and on a held-out scene family
(--held-out, default the shipped edge set: no cell trained on it) at K = --budget, the same
physical touches under every grid symmetry (`jaxtouch.experiments.symmetry`): the error as
labelled, the mean over all the labellings (the error of a material that lands any way up), the
worst ratio to the unrelabelled error, and the same for IDW (invariant by construction). Prints a
table and writes it with every row as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def cell_name(data_name: str, augment: bool) -> str:
    return f"{data_name}-{'augmented' if augment else 'plain'}"


def summarise(report: dict) -> dict:
    """One model on one test set: as labelled, averaged over the labellings, worst ratio; IDW."""
    rows = report["symmetries"]
    est = [r["estimator_error"] for r in rows]
    idw = [r["idw_error"] for r in rows]
    return {"error": est[0], "error_all_labellings": sum(est) / len(est), "worst_ratio": report["worst_ratio"],
            "idw_error": idw[0], "reduction_vs_idw": 100.0 * (idw[0] - est[0]) / idw[0],
            "reduction_all_labellings": 100.0 * (sum(idw) - sum(est)) / sum(idw)}


def format_table(doc: dict) -> str:
    sets = list(doc["test_sets"])
    head = "| trained on | augmentation | " + " | ".join(
        f"{s}: as labelled (vs IDW) | {s}: any labelling (vs IDW) | {s}: worst ratio" for s in sets) + " |"
    lines = [f"{doc['object']}, K = {doc['budget']}, {doc['configs']} test configurations x {doc['seeds']} seeds, "
             f"{doc['train']['steps']} steps x {doc['train']['members']} members; errors in mm", "",
             head, "|" + "---|" * (2 + 3 * len(sets))]
    for cell in doc["cells"]:
        parts = [cell["data"], "on" if cell["augment"] else "off"]
        for s in sets:
            r = cell["test"][s]
            parts += [f"{1e3 * r['error']:.1f} ({r['reduction_vs_idw']:+.1f} %)",
                      f"{1e3 * r['error_all_labellings']:.1f} ({r['reduction_all_labellings']:+.1f} %)",
                      f"{r['worst_ratio']:.2f}x"]
        lines.append("| " + " | ".join(parts) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--object", default="cloth", choices=("rope", "cloth", "softbody"))
    p.add_argument("--old-data", required=True, help="the drop-only dataset .npz (e.g. from the git history)")
    p.add_argument("--data", default=None, help="the scene-family dataset .npz (default: the shipped one)")
    p.add_argument("--held-out", default=None,
                   help="a held-out scene family scored beside the two test splits (default: the shipped "
                        "<object>_edge set where there is one; 'none' to leave it out)")
    p.add_argument("--work", required=True, help="directory of the four trained checkpoints")
    p.add_argument("--steps", type=int, default=2500, help="Adam steps per member (default 2500)")
    p.add_argument("--members", type=int, default=5, help="ensemble size (default 5)")
    p.add_argument("--configs", type=int, default=100, help="first n test configurations of each set (default 100)")
    p.add_argument("--seeds", type=int, default=2, help="touch-set seeds (default 2)")
    p.add_argument("--budget", type=int, default=None, help="touches K (default: the object's lowest budget)")
    p.add_argument("--out", default=None, help="also write the result as JSON here")
    args = p.parse_args(argv)
    for name in ("steps", "members", "configs", "seeds"):
        if getattr(args, name) < 1:
            p.error(f"--{name} must be at least 1, got {getattr(args, name)}")

    import jax

    import jaxtouch
    from jaxtouch import baselines
    from jaxtouch.core import data
    from jaxtouch.core.errors import JaxtouchError
    from jaxtouch.estimator.model import ModelConfig
    from jaxtouch.estimator.train import TrainConfig, train
    from jaxtouch.experiments.symmetry import symmetry_report

    try:
        from jaxtouch.core.assets import dataset_file

        sets = {"drop-only": (args.old_data, data.load(args.old_data)),
                "families": (args.data or args.object, data.load(args.data or args.object))}
        held = None if args.held_out == "none" else args.held_out
        if args.held_out is None and dataset_file(args.object, "edge").is_file():
            held = dataset_file(args.object, "edge")     # the shipped held-out family
        held_ds = None if held is None else data.load(held)
        for path, ds in [*sets.values(), (held, held_ds)]:
            if ds is not None and ds.object != args.object:
                raise JaxtouchError(f"{path} holds {ds.object} configurations, not {args.object}")
        # The configurations each model is scored on: both test splits, and every configuration of
        # the held-out family (none of them was trained on).
        tests = {name: (str(path), ds.test.positions[: args.configs]) for name, (path, ds) in sets.items()}
        if held_ds is not None:
            tests["held-out"] = (str(held), held_ds.positions[: args.configs])
        spec = sets["families"][1].spec
        budget = args.budget or min(spec.budgets)
        if not 1 <= budget <= spec.n_vertices:
            raise JaxtouchError(f"--budget must be in 1..{spec.n_vertices}, got {budget}")
        power = baselines.load_baselines(args.object).idw_power
        work = Path(args.work)
        cells = []
        for data_name, (path, ds) in sets.items():
            for augment in (False, True):
                out = work / cell_name(data_name, augment)
                if not (out / "config.json").is_file():
                    print(f"training {out.name}", flush=True)
                    train(ds, ModelConfig.for_object(args.object),
                          TrainConfig(steps=args.steps, members=args.members, seed=0, augment_symmetry=augment),
                          out, progress=False, data_source=str(path))
                est = jaxtouch.load(out)
                test = {}
                for test_name, (_, x) in tests.items():
                    test[test_name] = summarise(symmetry_report(est, power, x, jax.random.key(0), budget=budget,
                                                                seeds=args.seeds))
                cells.append({"data": data_name, "augment": augment, "checkpoint": str(out), "test": test})
                print(f"scored {out.name}", flush=True)
    except JaxtouchError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    doc = {"object": args.object, "budget": budget, "configs": args.configs, "seeds": args.seeds,
           "idw_power": float(power), "device": jax.devices()[0].device_kind,
           "train": {"steps": args.steps, "members": args.members, "seed": 0},
           "test_sets": {k: v[0] for k, v in tests.items()},
           "cells": cells}
    print(format_table(doc))
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(json.dumps(doc, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
