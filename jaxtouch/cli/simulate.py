"""`jaxtouch simulate`: generate a dataset of settled configurations of one object."""

from __future__ import annotations

import argparse
import sys

from jaxtouch.cli import _args


def _slots(text: str) -> tuple[int, int]:
    try:
        a, b = text.split(":")
        return int(a), int(b)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected START:STOP (e.g. 0:250), got {text!r}") from None


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="simulate settled rope/cloth/softbody configurations into a dataset .npz",
        description="Simulate n settled configurations (MuJoCo flex) and write a dataset file. "
        "Deterministic for a given seed and backend. With --slots A:B only configurations A..B-1 "
        "of the n are simulated (the same ones a full run makes); join pieces with "
        "`jaxtouch merge-datasets`.",
    )
    _args.add_object_arg(p)
    p.add_argument("--n", type=int, required=True, help="number of configurations of the dataset")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--backend", default="auto", choices=("auto", "mjx", "c"),
                   help="c: C MuJoCo on threads; mjx: MJX impl=warp; auto: mjx on a GPU, else c")
    p.add_argument("--slots", type=_slots, default=None, metavar="START:STOP",
                   help="simulate only configurations START..STOP-1 of the n (a piece of the dataset)")
    p.add_argument("--workers", type=int, default=None, help="C backend threads (default: all cores)")
    p.add_argument("--batch-worlds", "--batch-size", dest="batch_worlds", type=int, default=1024,
                   help="MJX world slots of the compiled batch (default 1024): more worlds stream "
                   "through them, a finished world's slot taking the next; fewer are rounded up to a "
                   "power of two, the extra slots filled with spare attempts")
    p.add_argument("--devices", default="auto",
                   help="MJX: devices to split each world batch over, 'auto' (every device JAX sees) or "
                   "a count; one device runs the plain program (default auto)")
    p.add_argument("--mjx-iterations", type=int, default=None, metavar="N",
                   help="MJX: most constraint-solver iterations per step (default: the object's config, "
                   "SimConfig.mjx_iterations; 100 is MuJoCo's converged default); C always runs MuJoCo's")
    p.add_argument("--family", action="append", default=None, metavar="NAME",
                   help="scene family to draw every world from (repeat for an equal mix; default: the "
                   "object's training mixture). A held-out family (edge) makes an out-of-distribution "
                   "test set; the family of each configuration is recorded in the file")
    p.add_argument("--test-fraction", type=float, default=None,
                   help="share labelled 'test' (default 0.2; 1.0, every configuration, when every "
                   "--family is held out)")
    p.add_argument("--out", required=True, help="output .npz path")
    _args.declare_outputs(p, out=(".npz",))
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import numpy as np
    from tqdm import tqdm

    from jaxtouch.cli._args import require_positive
    from jaxtouch.core.data import save_dataset
    from jaxtouch.sim import SimReport, SimulationError, simulate
    from jaxtouch.sim.config import get_sim_config
    from jaxtouch.sim.core import resolve_backend

    require_positive(args, "n", "batch_worlds", "workers", "mjx_iterations")
    cfg = get_sim_config(args.object)
    heldout = set(cfg.heldout_families)
    only_heldout = bool(args.family) and set(args.family) <= heldout
    if args.test_fraction is None:
        args.test_fraction = 1.0 if only_heldout else 0.2
    top = 1.0 if only_heldout else 1.0 - 1e-12
    if not 0.0 <= args.test_fraction <= top:
        raise SimulationError(f"--test-fraction must be in [0, 1){' or 1 for held-out families' if only_heldout else ''}, "
                              f"got {args.test_fraction}")
    lo, hi = args.slots if args.slots is not None else (0, args.n)
    if not 0 <= lo < hi <= args.n:  # here, before the progress bar is drawn
        raise SimulationError(f"--slots {lo}:{hi} must satisfy 0 <= START < STOP <= --n {args.n}")
    backend = resolve_backend(args.backend)
    config = None
    if args.mjx_iterations is not None:
        if backend != "mjx":
            raise SimulationError("--mjx-iterations sets the MJX-warp solver: use it with --backend mjx "
                                  "(C MuJoCo runs its own Newton solver)")
        config = cfg.replace(mjx_iterations=args.mjx_iterations)
    mesh = None
    if backend == "mjx":
        from jaxtouch.core import sharding

        mesh = sharding.make_mesh(sharding.MeshConfig.parse(args.devices))
    report = SimReport()
    with tqdm(total=max(hi - lo, 0), desc=f"simulate {args.object}", unit="world", file=sys.stderr) as bar:
        dataset = simulate(
            args.object, args.n, args.seed, args.backend, slots=args.slots, workers=args.workers,
            batch_size=args.batch_worlds, test_fraction=args.test_fraction, progress=bar.update,
            report=report, log=lambda line: tqdm.write(line, file=sys.stderr), mesh=mesh,
            families=tuple(args.family) if args.family else None, config=config,
        )
    path = save_dataset(dataset, args.out)
    print(f"wrote {path}: {len(dataset)} {args.object} configurations {lo}:{hi} of {args.n} "
          f"({dataset.backend} backend), {report.n_rejected} rejected and replaced {dict(report.reasons)}, "
          f"severity {dataset.severity.min():.3f}..{dataset.severity.max():.3f}, families "
          f"{ {str(k): int(v) for k, v in zip(*np.unique(dataset.family, return_counts=True))} }")
    return 0
