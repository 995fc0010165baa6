"""Where the oracle step's time goes on a GPU: device time per kernel, from JAX's profiler.

    PYTHONPATH=. python benchmarks/profile_oracle.py [--steps xla,gemm,pallas] [--top 12]

Builds the expected oracle step of `benchmarks/bench_oracle.py`'s default setup (cloth, the
shipped 5-member estimator, K = 15, 400 candidates x 4 draws) by XLA (`xla`), by the split
model with its tail as large XLA products (`gemm`) and with the fused Pallas tail (`pallas`,
`pallas_rows`), runs each a few times under `jax.profiler.trace`, and prints for each step its
kernels' device time per step (summed over the kernels of one name), largest first, with
their share of the step's device time.
"""

from __future__ import annotations

import argparse
import collections
import functools
import glob
import sys
import tempfile


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--steps", default="xla,gemm,pallas")
    p.add_argument("--top", type=int, default=12)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args(argv)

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
    steps = {
        "xla": lambda t, v, e: oracle.candidate_errors(belief, t, v, e),
        "gemm": lambda t, v, e: oracle.candidate_errors_fused(belief, t, v, e, tail="gemm"),
        "pallas": lambda t, v, e: oracle.candidate_errors_fused(belief, t, v, e, tail="pallas"),
        "pallas_rows": lambda t, v, e: oracle.candidate_errors_fused(belief, t, v, e, tail="pallas_rows"),
    }
    print(f"device {jax.devices()[0].device_kind}; cloth, {spec.n_vertices} candidates x {offsets.shape[0]} draws")
    for name in args.steps.split(","):
        step = jax.jit(steps[name]).lower(touches, vertices, offsets).compile()
        jax.block_until_ready(step(touches, vertices, offsets))
        out = tempfile.mkdtemp()
        with jax.profiler.trace(out):
            for _ in range(args.repeats):
                jax.block_until_ready(step(touches, vertices, offsets))
        (path,) = glob.glob(f"{out}/**/*.xplane.pb", recursive=True)
        per_kernel = collections.Counter()
        for plane in ProfileData.from_file(path).planes:
            if not plane.name.startswith("/device:GPU"):
                continue
            for line in plane.lines:
                if "stream" not in line.name.lower():       # kernels and copies, not the XLA op lines
                    continue
                for event in line.events:
                    per_kernel[event.name] += event.duration_ns / args.repeats
        total = sum(per_kernel.values())
        if not total:
            lines = {pl.name: [ln.name for ln in pl.lines] for pl in ProfileData.from_file(path).planes}
            print(f"\n{name}: no device kernels found; the profile's planes and lines: {lines}")
            continue
        print(f"\n{name}: {total / 1e6:.2f} ms of device time per step, {len(per_kernel)} kernels")
        for kernel, ns in per_kernel.most_common(args.top):
            print(f"  {ns / 1e6:8.3f} ms {100 * ns / total:5.1f} %  {kernel[:110]}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
