"""`jaxtouch simulate`: generate a dataset of settled configurations of one object."""

from __future__ import annotations

import argparse


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate settled rope/cloth/softbody configurations into a dataset .npz",
        description="Simulate n settled configurations (MuJoCo flex) and write a dataset file. "
        "Deterministic for a given seed and backend.",
    )
    p.add_argument("--object", required=True, choices=("rope", "cloth", "softbody"))
    p.add_argument("--n", type=int, required=True, help="number of configurations")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=("auto", "mjx", "c"),
                   help="c: C MuJoCo on threads; mjx: MJX impl=warp; auto: mjx on a GPU, else c")
    p.add_argument("--workers", type=int, default=None, help="C backend threads (default: all cores)")
    p.add_argument("--batch-size", type=int, default=256, help="MJX worlds per compiled batch")
    p.add_argument("--test-fraction", type=float, default=0.2)
    p.add_argument("--out", required=True, help="output .npz path")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from jaxtouch.data import save_dataset
    from jaxtouch.sim import SimReport, SimulationError, simulate

    if not 0.0 <= args.test_fraction < 1.0:
        raise SimulationError(f"--test-fraction must be in [0, 1), got {args.test_fraction}")
    if args.workers is not None and args.workers < 1:
        raise SimulationError(f"--workers must be at least 1, got {args.workers}")
    report = SimReport()
    with tqdm(total=args.n, desc=f"simulate {args.object}", unit="world") as bar:
        def progress(k):
            bar.update(k)
        dataset = simulate(
            args.object, args.n, args.seed, args.backend, workers=args.workers,
            batch_size=args.batch_size, test_fraction=args.test_fraction, progress=progress,
            report=report,
        )
    path = save_dataset(dataset, args.out)
    print(f"wrote {path}: {len(dataset)} {args.object} configurations ({dataset.backend} backend), "
          f"{report.n_rejected} rejected and replaced {dict(report.reasons)}, "
          f"severity {dataset.severity.min():.3f}..{dataset.severity.max():.3f}")
    return 0
