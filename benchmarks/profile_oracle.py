"""Where the oracle step's time goes on a GPU: device time per kernel, from JAX's profiler.

    PYTHONPATH=. python benchmarks/profile_oracle.py [--steps xla,gemm,pallas] [--top 12]

Builds the expected oracle step of `benchmarks/bench_oracle.py`'s default setup (cloth, the
shipped 5-member estimator, K = 15, 400 candidates x 4 draws) by XLA (`xla`), by the split
model with its tail as large XLA products (`gemm`) and with the fused Pallas tail (`pallas`,
`pallas_rows`, `hopper`), runs each a few times under `jax.profiler.trace`, and prints for each step its
kernels' device time per step (summed over the kernels of one name), largest first, with
their share of the step's device time; beside it the span from the first kernel's start to the
last one's end and the wall-clock time of a step (median of 10, outside the profiler), so that
idle time between kernels shows.
"""

from __future__ import annotations

import argparse
import collections
import functools
import glob
import statistics
import sys
import tempfile
import time

STEPS = ("xla", "gemm", "pallas", "pallas_rows", "hopper")
"""The oracle step by XLA, or by the split model with each of `jaxtouch.estimator.fused`'s tails."""


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", default="xla,gemm,pallas", help=f"comma-separated: {', '.join(STEPS)}")
    p.add_argument("--top", type=int, default=12)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)
    if not all(step in STEPS for step in args.steps.split(",")):
        p.error(f"--steps: {args.steps!r} is not a comma-separated list of {', '.join(STEPS)}")
    if args.top < 1 or args.repeats < 1:
        p.error("--top and --repeats must be at least 1")

    import jax
    import jax.numpy as jnp
    from jax.profiler import ProfileData

    from jaxtouch.active import oracle
    from jaxtouch.core import data
    from jaxtouch.core.objects import get_object
    from jaxtouch.core.touch import random_touches
    from jaxtouch.estimator import load

    spec = get_object("cloth")
    est = load.load("cloth")
    belief = functools.partial(est.ensemble.belief, est.params)
    vertices = jnp.asarray(data.load("cloth").test.positions[0])
    touches = random_touches(jax.random.key(3), vertices, 14, 15)
    offsets = oracle.variant_offsets("expected", jax.random.key(4), oracle.DEFAULT_DRAWS, None, None, None)

    def step_of(name):
        """The oracle step by XLA ('xla') or by the split model with that tail."""
        if name == "xla":
            return lambda t, v, e: oracle.candidate_errors(belief, t, v, e)
        return lambda t, v, e: oracle.candidate_errors_fused(belief, t, v, e, tail=name)

    print(f"device {jax.devices()[0].device_kind}; cloth, {spec.n_vertices} candidates x {offsets.shape[0]} draws")
    for name in args.steps.split(","):
        step = jax.jit(step_of(name)).lower(touches, vertices, offsets).compile()
        jax.block_until_ready(step(touches, vertices, offsets))
        walls = []
        for _ in range(10):
            t0 = time.perf_counter()
            jax.block_until_ready(step(touches, vertices, offsets))
            walls.append(time.perf_counter() - t0)
        out = tempfile.mkdtemp()
        with jax.profiler.trace(out):
            for _ in range(args.repeats):
                jax.block_until_ready(step(touches, vertices, offsets))
        (path,) = glob.glob(f"{out}/**/*.xplane.pb", recursive=True)
        per_kernel = collections.Counter()
        starts, ends = [], []
        for plane in ProfileData.from_file(path).planes:
            if not plane.name.startswith("/device:GPU"):
                continue
            for line in plane.lines:
                if "stream" not in line.name.lower():       # kernels and copies, not the XLA op lines
                    continue
                for event in line.events:
                    per_kernel[event.name] += event.duration_ns / args.repeats
                    starts.append(event.start_ns)
                    ends.append(event.end_ns)
        total = sum(per_kernel.values())
        if not total:
            lines = {pl.name: [ln.name for ln in pl.lines] for pl in ProfileData.from_file(path).planes}
            print(f"\n{name}: no device kernels found; the profile's planes and lines: {lines}")
            continue
        span = (max(ends) - min(starts)) / args.repeats
        print(f"\n{name}: {total / 1e6:.2f} ms of device time per step, {len(per_kernel)} kernels; first kernel "
              f"to last {span / 1e6:.2f} ms per step; wall clock {statistics.median(walls) * 1e3:.2f} ms per step")
        for kernel, ns in per_kernel.most_common(args.top):
            print(f"  {ns / 1e6:8.3f} ms {100 * ns / total:5.1f} %  {kernel[:110]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
