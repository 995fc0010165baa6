"""C MuJoCo's CG at an iteration cap against its Newton: a CPU check of capping MJX-warp's CG.

The cloth caps MJX-warp's CG solver at `SimConfig.mjx_iterations` iterations a step (20), which
makes the card 1.6x faster (docs/simulation.md). MJX-warp on a CPU is too slow for whole cloth
settles, so this asks the same question of C MuJoCo, whose CG is the algorithm MuJoCo Warp runs:
the same seed and slots simulated with C's Newton (what the shipped sets use), its CG converged
(100 iterations) and its CG at the cap, each compared with `jaxtouch.sim.agreement` (settle rate,
severity, area ratio, face-down, per-vertex statistics). On the card itself the question is
answered by `backend_agreement.py` on a MJX-warp set (tools/gpu_host/regenerate.sh).

    python experiments/cg_cap_proxy.py --n 96 --caps 20,100 --out results/cg_cap/seed0
    python experiments/cg_cap_proxy.py --n 96 --seed 1 --caps 20 --out results/cg_cap/seed1
    python experiments/cg_cap_proxy.py --object softbody --n 96 --caps 20,100 --out results/cg_cap/softbody_seed0

Writes <out>/<solver>.npz for each solver (resumable: a finished one is kept) and <out>/agreement.json
(only the JSON is committed).
"""

import argparse
import json
import os
import sys
import time


def _simulate(obj: str, solver: str, n: int, seed: int, workers: int):
    """A C MuJoCo dataset of `obj` with `solver`: 'newton' or 'cgN' (CG at most N iterations)."""
    import mujoco

    from jaxtouch.sim import scenes
    from jaxtouch.sim.core import simulate

    plain = scenes.Scene.model

    def model(self):
        m = plain(self)
        if solver != "newton":
            m.opt.solver = mujoco.mjtSolver.mjSOL_CG
            m.opt.iterations = int(solver[2:])
        return m

    scenes.Scene.model = model          # the C backend builds each thread's model through it
    try:
        return simulate(obj, n, seed=seed, backend="c", workers=workers)
    finally:
        scenes.Scene.model = plain


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--object", default="cloth", choices=("cloth", "softbody"),
                   help="the object (default cloth; the soft body's MJX-warp CG runs uncapped, at 100)")
    p.add_argument("--n", type=int, default=96, help="configurations per solver (default 96)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--caps", default="20,100", help="CG iteration caps, comma-separated (default 20,100)")
    p.add_argument("--workers", type=int, default=os.cpu_count())
    p.add_argument("--out", required=True, help="folder for the datasets and agreement.json")
    args = p.parse_args(argv)
    try:
        caps = [int(c) for c in args.caps.split(",") if c]
    except ValueError:
        print(f"error: --caps must be integers, got {args.caps!r}", file=sys.stderr)
        return 2
    if args.n < 1 or not caps or min(caps) < 1:
        print("error: --n and every cap must be at least 1", file=sys.stderr)
        return 2

    from jaxtouch.core import data
    from jaxtouch.sim.agreement import backend_agreement, format_agreement

    os.makedirs(args.out, exist_ok=True)
    sets, seconds = {}, {}
    for solver in ["newton"] + [f"cg{c}" for c in caps]:
        path = os.path.join(args.out, f"{solver}.npz")
        if os.path.exists(path):                      # resumable: a finished solver is kept
            sets[solver] = data.load_dataset(path)
            continue
        t = time.perf_counter()
        sets[solver] = _simulate(args.object, solver, args.n, args.seed, args.workers)
        seconds[solver] = time.perf_counter() - t
        data.save_dataset(sets[solver], path)
        print(f"{solver}: {args.n} configurations in {seconds[solver]:.0f} s", flush=True)
    record = {"object": args.object, "n": args.n, "seed": args.seed, "workers": args.workers, "seconds": seconds, "pairs": {}}
    pairs = [(f"cg{c}", "newton") for c in caps] + [(f"cg{c}", f"cg{max(caps)}") for c in caps if c != max(caps)]
    for a, b in pairs:
        result = backend_agreement(sets[a], sets[b])
        print(f"\n{a} vs {b}\n" + format_agreement(result))
        record["pairs"][f"{a}_vs_{b}"] = result
    with open(os.path.join(args.out, "agreement.json"), "w") as f:
        json.dump(record, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
