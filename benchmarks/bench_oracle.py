"""Benchmark: one expected-EER oracle step against the device's floor, vs a Python loop; learned step.

    PYTHONPATH=. python benchmarks/bench_oracle.py [--object cloth --budget 15 --draws 4] [--json out.json]

The oracle step scores every candidate of a state with K-1 touches (choosing the K-th):
for each of the N candidates and each of the D noise draws it reconstructs with the
ensemble (M member networks) and measures the true error (`jaxtouch.active.oracle`, variant
`expected`; `--variant clairvoyant` or `noise_free` time one reconstruction per candidate).
Five ways:

  vectorized  one jitted program, vmap over all N candidates x D draws (`oracle.candidate_errors`)
  fused       the same errors with the estimator's per-vertex tail as one Pallas kernel over every
              candidate x draw x member (`impl='fused'`, `jaxtouch.estimator.fused`), or as two
              (`--fused-tails pallas_rows`: the attention, then the row-wise layers over every
              row), timed for each kernel tiling of `--fused-tilings` (rows per program x warps
              x hidden columns per slice [x pipeline stages]), or as those two with the second
              on Hopper's tensor cores (`--fused-tails hopper`, `jaxtouch.estimator.hopper`,
              timed for each attention tile of `--attention-tiles`); GPU only by
              default (`--fused on` elsewhere runs Pallas's interpreter: correct, not fast)
  split       the fused path's split model (touch-independent query work once, values folded into
              the output projection) with its tail in plain XLA, no kernel: one touch set at a
              time, vmapped (`tail='reference'`), and as large products over every set
              (`tail='gemm'`, `jaxtouch.estimator.fused.tail_gemm`)
  loop        a Python loop over candidates and draws, each a jitted single reconstruction
              (`oracle.candidate_errors_loop`), the same arithmetic (`--loop-repeats 0` skips it)
  learned     one jitted program: one ensemble belief + features + MLP over the N candidates

The floor is the work the step cannot avoid: N x D ensemble forward passes. Their FLOPs are
N x D times XLA's count of ONE ensemble forward pass with K touches (so a program that
wastes work does not raise its own floor), the bytes the fewest the step must move
(parameters, touches and truth read once, errors written once). The device's two ceilings
are measured (a large float32 matrix product and a large copy), and the floor is
max(FLOPs / matmul rate, bytes / copy bandwidth). XLA's count of the whole compiled oracle
program is reported beside it. Times are medians of repeats after warm-up.

Uses the shipped estimator and acquisition checkpoints when present; otherwise randomly
initialised networks of the same architecture (timing does not depend on the weights).
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np


def median_time(fn, repeats: int) -> float:
    fn()  # warm-up (compile, allocation)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn())
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def ceilings(size: int, repeats: int) -> tuple[float, float]:
    """(matmul FLOP/s, copy bytes/s) measured on the default device, float32 random data."""
    ka, kb = jax.random.split(jax.random.key(123))
    a = jax.random.normal(ka, (size, size), jnp.float32)
    b = jax.random.normal(kb, (size, size), jnp.float32)
    matmul = jax.jit(lambda x, y: x @ y)
    t = median_time(lambda: matmul(a, b), repeats)
    flops = 2 * size**3 / t
    n = 64 * 2**20 if jax.default_backend() != "cpu" else 8 * 2**20
    x = jax.random.normal(ka, (n,), jnp.float32)
    copy = jax.jit(lambda v: v * 1.0000001)  # forces a read and a write of every element
    t = median_time(lambda: copy(x), repeats)
    return flops, 2 * 4 * n / t


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--object", default="cloth")
    p.add_argument("--members", type=int, default=5)
    p.add_argument("--budget", type=int, default=15, help="K: the step chooses touch K given K-1 touches")
    p.add_argument("--width", type=int, default=128, help="model width when no shipped estimator is found")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--loop-repeats", type=int, default=1, help="repeats of the (slow) Python loop")
    p.add_argument("--oracle-batch-size", type=int, default=None, help="chunk candidates (default: all at once)")
    p.add_argument("--draws", type=int, default=None, help="noise draws D of the expected oracle (default: oracle.DEFAULT_DRAWS)")
    p.add_argument("--variant", default="expected", choices=("expected", "noise_free", "clairvoyant"))
    p.add_argument("--ceiling-size", type=int, default=None, help="matmul size for the FLOP ceiling")
    p.add_argument("--fused", default="auto", choices=("auto", "on", "off"),
                   help="time the fused oracle (auto: on a GPU only)")
    p.add_argument("--fused-tilings", default="128x8x32,128x8x32x2,64x4x32x3,128x8x64,128x4x64",
                   help="comma-separated ROWSxWARPSxCHUNK[xSTAGES] kernel tilings of the fused oracle to time "
                        "(vertex rows and Triton warps per program, hidden columns per slice, pipeline "
                        "stages of the slice loop; 1, the default: unrolled)")
    p.add_argument("--fused-tails", default="pallas",
                   help="comma-separated tails of the fused oracle to time at every tiling: pallas (one "
                        "kernel), pallas_rows (an attention kernel, then a row-wise kernel), hopper (the "
                        "row-wise kernel on Hopper's tensor cores; timed at each --attention-tiles, the "
                        "tilings do not apply)")
    p.add_argument("--attention-tiles", default="auto",
                   help="comma-separated vertex rows per program of the hopper tail's attention kernel, one "
                        "run each (powers of two >= 16; auto: the fewest padded rows)")
    p.add_argument("--split", action="store_true",
                   help="also time the split model with its tail in plain XLA (the fused path without its kernel)")
    p.add_argument("--json", default=None, help="write the numbers to this JSON file")
    args = p.parse_args(argv)
    tilings = []
    for tiling in args.fused_tilings.split(","):
        fields = tiling.lower().split("x")
        if len(fields) not in (3, 4) or not all(f.isdigit() and int(f) > 0 for f in fields):
            p.error(f"--fused-tilings: {tiling!r} is not ROWSxWARPSxCHUNK[xSTAGES] (positive integers)")
        tilings.append((tiling, *[int(f) for f in fields], *([1] if len(fields) == 3 else [])))
    tails = args.fused_tails.split(",")
    if not all(t in ("pallas", "pallas_rows", "hopper") for t in tails):
        p.error(f"--fused-tails: {args.fused_tails!r} is not a comma-separated list of pallas, pallas_rows, hopper")
    attention_tiles = []
    for a in args.attention_tiles.split(","):
        if a != "auto" and not (a.isdigit() and int(a) >= 16 and int(a) & (int(a) - 1) == 0):
            p.error(f"--attention-tiles: {a!r} is not auto or a power of two >= 16")
        attention_tiles.append(None if a == "auto" else int(a))

    from jaxtouch.active import acquisition, oracle
    from jaxtouch.active.rollout import PolicyContext, choose
    from jaxtouch.core import data
    from jaxtouch.core.objects import get_object
    from jaxtouch.core.touch import random_touches, touch_noise
    from jaxtouch.estimator import load as estimator
    from jaxtouch.estimator.ensemble import Ensemble
    from jaxtouch.estimator.model import ModelConfig

    spec = get_object(args.object)
    n = spec.n_vertices
    try:
        est = estimator.load(args.object)
        ensemble, params, source = est.ensemble, est.params, f"shipped estimator {est.path}"
    except Exception as e:  # no shipped checkpoint yet: same architecture, random weights
        ensemble = Ensemble(ModelConfig(grid_shape=spec.grid_shape, width=args.width))
        params = ensemble.init(jax.random.key(0), args.members)
        source = f"random-init xattn width {args.width} ({type(e).__name__})"
    members = int(jax.tree.leaves(params)[0].shape[0])
    try:
        acq_params, acq_config, _ = acquisition.load(acquisition.default_path(args.object))
        acq_source = "shipped acquisition"
    except Exception:
        acq_config = acquisition.AcquisitionConfig()
        acq_params = acquisition.init(jax.random.key(1), acq_config)
        acq_source = "random-init acquisition"

    try:
        vertices = jnp.asarray(data.load(args.object).test.positions[0])
    except Exception:
        vertices = jnp.asarray(data.synthetic(args.object, 1, seed=0).positions[0])
    noise = touch_noise(jax.random.key(2), n)
    touches = random_touches(jax.random.key(3), vertices, args.budget - 1, args.budget)
    grid = jnp.asarray(spec.grid_coords())
    draws = oracle.DEFAULT_DRAWS if args.draws is None else args.draws
    # The observation offsets of the variant: (D, 3) common draws, one zero, or (N, 1, 3) clairvoyant.
    offsets = oracle.variant_offsets(args.variant, jax.random.key(4), draws, None, noise, None)
    passes = n * int(offsets.shape[-2])       # ensemble forward passes per step: candidates x draws

    def oracle_step(p, t, v, e, batch_size=args.oracle_batch_size):
        errors = oracle.candidate_errors(functools.partial(ensemble.belief, p), t, v, e, batch_size)
        return choose(-errors, t.touched(n)), errors

    def split_step(p, t, v, e, **options):
        """The split model's step: `options` of `oracle.candidate_errors_fused` (tail, tiling)."""
        errors = oracle.candidate_errors_fused(functools.partial(ensemble.belief, p), t, v, e,
                                               args.oracle_batch_size, **options)
        return choose(-errors, t.touched(n)), errors

    def learned_step(p, ap, t):
        belief = ensemble.belief(p, t)
        ctx = PolicyContext(belief=belief, touches=t, grid=grid, belief_fn=None)
        return choose(-acquisition.predict(ap, acq_config, ctx), t.touched(n))

    oracle_jit = jax.jit(oracle_step)
    learned_jit = jax.jit(learned_step)
    t0 = time.perf_counter()
    compiled = oracle_jit.lower(params, touches, vertices, offsets).compile()
    compile_s = time.perf_counter() - t0
    # Count FLOPs on the unchunked program: XLA's cost analysis counts a lax.map loop body once.
    counted = compiled if args.oracle_batch_size is None else jax.jit(
        lambda *a: oracle_step(*a, batch_size=None)).lower(params, touches, vertices, offsets).compile()

    def cost_of(c):
        c = c.cost_analysis()
        c = c[0] if isinstance(c, (list, tuple)) else c
        return float(c.get("flops", float("nan"))), float(c.get("bytes accessed", float("nan")))

    xla_flops, bytes_accessed = cost_of(counted)
    # One ensemble forward pass with K touches (the tentative set): the unit of the floor.
    one_pass = jax.jit(lambda p, t: ensemble.belief(p, t).mean).lower(
        params, touches.add(jnp.int32(0), vertices[0])).compile()
    pass_flops = cost_of(one_pass)[0]
    flops = passes * pass_flops
    param_bytes = sum(x.size * x.dtype.itemsize for x in jax.tree.leaves(params))
    min_bytes = param_bytes + 4 * (touches.positions.size + touches.vertex_ids.size + touches.mask.size
                                   + vertices.size + offsets.size + n)

    vec_s = median_time(lambda: compiled(params, touches, vertices, offsets), args.repeats)
    choice_vec, errors_vec = compiled(params, touches, vertices, offsets)

    def versus_vectorized(step) -> dict:
        """Median seconds of a compiled step, and whether it makes the vectorized step's choice."""
        seconds = median_time(lambda: step(params, touches, vertices, offsets), args.repeats)
        choice, errors = step(params, touches, vertices, offsets)
        return {"seconds": seconds, "same_choice": int(choice) == int(choice_vec),
                "max_abs_error_difference": float(jnp.max(jnp.abs(errors - errors_vec)))}

    loop_s, choice_loop, max_diff = None, int(choice_vec), None     # None: the loop was not run
    if args.loop_repeats > 0:
        # The loop's jitted single reconstruction is compiled by a first full pass (warm-up).
        oracle.candidate_errors_loop(lambda tt: ensemble.belief(params, tt), touches, vertices, offsets)
        loop_times = []
        for _ in range(args.loop_repeats):
            t0 = time.perf_counter()
            errors_loop = oracle.candidate_errors_loop(lambda tt: ensemble.belief(params, tt), touches, vertices, offsets)
            loop_times.append(time.perf_counter() - t0)
        loop_s = statistics.median(loop_times)
        touched = np.asarray(touches.touched(n))
        choice_loop = int(np.argmin(np.where(touched, np.inf, errors_loop)))
        max_diff = float(np.max(np.abs(np.asarray(errors_vec) - errors_loop)))
    learned_s = median_time(lambda: learned_jit(params, acq_params, touches), args.repeats)
    split_runs = []
    if args.split:
        for tail in ("reference", "gemm"):
            step = jax.jit(functools.partial(split_step, tail=tail)).lower(params, touches, vertices, offsets).compile()
            split_runs.append({"tail": tail, **versus_vectorized(step), "bytes_accessed_xla": cost_of(step)[1]})

    fused_runs = []
    if args.fused == "on" or (args.fused == "auto" and jax.default_backend() == "gpu"):
        for tail in tails:
            runs = [(tiling, {"block_rows": rows, "num_warps": warps, "chunk": chunk, "num_stages": stages})
                    for tiling, rows, warps, chunk, stages in tilings]
            if tail == "hopper":
                runs = [(f"attention {a or 'auto'}", {"attention_tile": a}) for a in attention_tiles]
            for tiling, options in runs:
                fn = jax.jit(functools.partial(split_step, tail=tail, **options))
                run = {"tail": tail, "tiling": tiling}
                t0 = time.perf_counter()
                try:
                    step = fn.lower(params, touches, vertices, offsets).compile()
                except Exception as e:  # a tiling the card's compiler rejects (registers, shared memory)
                    fused_runs.append(run | {"error": f"{type(e).__name__}: {str(e).splitlines()[0][:200]}"})
                    continue
                fused_runs.append(run | {"compile_s": time.perf_counter() - t0, **versus_vectorized(step)})
    timed = [r for r in fused_runs if "seconds" in r]
    best = min(timed, key=lambda r: r["seconds"]) if timed else None

    size = args.ceiling_size or (8192 if jax.default_backend() != "cpu" else 1024)
    matmul_rate, copy_rate = ceilings(size, args.repeats)
    floor_compute, floor_memory = flops / matmul_rate, min_bytes / copy_rate
    floor = max(floor_compute, floor_memory)

    result = {
        "object": spec.name, "members": members, "budget": args.budget, "candidates": n,
        "variant": args.variant, "draws": int(offsets.shape[-2]), "forward_passes": passes,
        "device": jax.devices()[0].device_kind, "backend": jax.default_backend(),
        "date": time.strftime("%Y-%m-%d", time.gmtime()), "host_cpus": os.cpu_count(), "estimator": source,
        "acquisition": acq_source, "oracle_batch_size": args.oracle_batch_size,
        "oracle_vectorized_s": vec_s, "oracle_loop_s": loop_s,
        "loop_over_vectorized": None if loop_s is None else loop_s / vec_s,
        "learned_step_s": learned_s, "oracle_over_learned": vec_s / learned_s,
        "network_evaluations": {"oracle": passes * members, "learned": members, "learned_mlp_passes": 1},
        "same_choice": int(choice_vec) == choice_loop,
        "max_abs_error_difference": max_diff,
        "oracle_compile_s": compile_s, "forward_pass_flops": pass_flops, "floor_flops": flops,
        "oracle_flops_xla": xla_flops, "oracle_bytes_accessed_xla": bytes_accessed,
        "oracle_min_bytes": min_bytes, "achieved_flops_per_s": flops / vec_s,
        "matmul_ceiling_flops_per_s": matmul_rate, "matmul_ceiling_size": size, "copy_ceiling_bytes_per_s": copy_rate,
        "floor_s": floor, "floor_bound": "compute" if floor_compute >= floor_memory else "memory",
        "time_over_floor": vec_s / floor,
        "split": [r | {"over_floor": r["seconds"] / floor} for r in split_runs],
        "fused": fused_runs,
        "fused_best_tiling": best and best["tiling"], "fused_best_tail": best and best["tail"],
        "oracle_fused_s": best and best["seconds"],
        "fused_time_over_floor": best and best["seconds"] / floor,
        "vectorized_over_fused": best and vec_s / best["seconds"],
    }
    rows = [
        ("device", f"{result['device']} ({result['backend']})"),
        ("setup", f"{spec.name}, {members} members, K={args.budget}, {n} candidates x {result['draws']} draws "
                  f"({args.variant}); {source}"),
        ("oracle step, vectorized", f"{vec_s * 1e3:.2f} ms"),
        ("oracle step, Python loop", "not run (--loop-repeats 0)" if loop_s is None
         else f"{loop_s * 1e3:.1f} ms  ({loop_s / vec_s:.1f}x slower)"),
        ("same choice / max |diff|", "not compared" if loop_s is None
         else f"{result['same_choice']} / {max_diff:.2e}"),
        ("learned step", f"{learned_s * 1e3:.2f} ms  (oracle {vec_s / learned_s:.1f}x slower)"),
        ("network evaluations", f"oracle {passes * members} member passes, learned {members} + 1 MLP pass"),
        ("floor FLOPs", f"{passes} passes x {pass_flops:.3e} = {flops:.3e} -> {flops / vec_s / 1e9:.1f} GFLOP/s "
                        f"achieved (XLA counts {xla_flops:.3e} in the whole program)"),
        ("ceilings (measured)", f"matmul {matmul_rate / 1e9:.1f} GFLOP/s, copy {copy_rate / 1e9:.1f} GB/s"),
        ("floor", f"{floor * 1e3:.3f} ms ({result['floor_bound']}-bound); measured {vec_s / floor:.1f}x the floor"),
        ("XLA's traffic count", f"{bytes_accessed:.3e} bytes accessed by the vectorized program"),
    ]
    for r in split_runs:
        rows.append((f"split model, {r['tail']} tail", f"{r['seconds'] * 1e3:.2f} ms = {r['seconds'] / floor:.1f}x the "
                     f"floor; XLA counts {r['bytes_accessed_xla']:.3e} bytes; same choice {r['same_choice']}, "
                     f"max |diff| {r['max_abs_error_difference']:.2e}"))
    for r in fused_runs:
        if "error" in r:
            rows.append((f"fused {r['tail']} {r['tiling']}", f"not compiled: {r['error']}"))
        else:
            rows.append((f"fused {r['tail']} {r['tiling']}", f"{r['seconds'] * 1e3:.2f} ms = {r['seconds'] / floor:.1f}x the floor, "
                         f"vectorized/fused {vec_s / r['seconds']:.2f}; same choice {r['same_choice']}, "
                         f"max |diff| {r['max_abs_error_difference']:.2e}"))
    width = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{width}}  {v}")
    if args.json:
        from jaxtouch.core.fileio import atomic_path

        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps(result, indent=2) + "\n")
    return 0 if (result["same_choice"] and all(r["same_choice"] for r in split_runs)
                 and all(r.get("same_choice", True) for r in fused_runs)) else 1


if __name__ == "__main__":
    sys.exit(main())
