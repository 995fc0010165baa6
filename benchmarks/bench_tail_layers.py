"""How fast Triton (through Pallas) runs the estimator tail's row-wise layers, layer by layer.

    python benchmarks/bench_tail_layers.py [--rows 3200000] [--block-rows 128 --warps 8]

The oracle step's tail is a 128-wide MLP over every vertex of every touch set (cloth: 3.2 M rows
per step). This times, on random float32 data of those shapes, one kernel per line:
  xla_*     the same layers by XLA (cuBLAS/Triton GEMMs with fused elementwise ops)
  dot       Pallas: x @ W (128 -> 128), the bare product
  layer     Pallas: gelu(x @ W1 + b1) (128 -> 256)
  ffn       Pallas: x + gelu(LN(x) @ W1 + b1) @ W2 + b2 with the hidden width in 32-wide slices
and the Pallas ones again with bfloat16 operands (float32 accumulation); then the whole
row-wise chain of the tail (the feed-forward layer, LayerNorm, the decoder: `fused._rows`):
  xla_rows     by XLA
  hopper_rows  by the Hopper kernel (`jaxtouch.estimator.hopper`: wgmma, Mosaic GPU; Hopper only)
  hopper_rows_exact  the same with the exact tanh in GELU (`approx_math=False`)
each as ms, TFLOP/s (the products' FLOPs) and GB/s (the rows read and written once).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rows", type=int, default=3_200_000)
    p.add_argument("--block-rows", type=int, default=128)
    p.add_argument("--warps", type=int, default=8)
    p.add_argument("--stages", type=int, default=1)
    p.add_argument("--repeats", type=int, default=10)
    args = p.parse_args(argv)
    br = args.block_rows
    if br < 16 or br & (br - 1) or args.rows < br or args.rows % br:
        p.error(f"--block-rows must be a power of two >= 16 dividing --rows ({args.rows}), got {br}")
    if args.warps < 1 or args.stages < 1 or args.repeats < 1:
        p.error("--warps, --stages and --repeats must be at least 1")

    import flax.linen as nn
    import jax
    import jax.numpy as jnp
    from jax.experimental import pallas as pl
    from jax.experimental.pallas import triton as pltriton

    r, w, h = args.rows, 128, 256
    ks = jax.random.split(jax.random.key(0), 6)   # ks[4]: the row-wise chain's other weights
    x = jax.random.normal(ks[0], (r, w), jnp.float32)
    w1 = jax.random.normal(ks[1], (w, h), jnp.float32) / w ** 0.5
    b1 = jnp.zeros((h,), jnp.float32)
    w2 = jax.random.normal(ks[2], (h, w), jnp.float32) / h ** 0.5
    b2 = jnp.zeros((w,), jnp.float32)
    wsq = jax.random.normal(ks[3], (w, w), jnp.float32) / w ** 0.5

    def ln(v):
        m = jnp.mean(v, axis=-1, keepdims=True)
        var = jnp.maximum(jnp.mean(v * v, axis=-1, keepdims=True) - m * m, 0.0)
        return (v - m) * jax.lax.rsqrt(var + 1e-6)

    def timed(fn, *a):
        jax.block_until_ready(fn(*a))
        ts = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*a))
            ts.append(time.perf_counter() - t0)
        return statistics.median(ts)

    def call(kernel, out_cols, *weights):
        specs = [pl.BlockSpec((br, w), lambda i: (i, 0))] + [
            pl.BlockSpec(a.shape, lambda i, nd=a.ndim: (0,) * nd) for a in weights]
        return jax.jit(lambda xx, *ww: pl.pallas_call(
            kernel, out_shape=jax.ShapeDtypeStruct((r, out_cols), jnp.float32), grid=(r // br,),
            in_specs=specs, out_specs=pl.BlockSpec((br, out_cols), lambda i: (i, 0)),
            compiler_params=pltriton.CompilerParams(num_warps=args.warps, num_stages=args.stages),
            interpret=jax.default_backend() != "gpu")(xx, *ww))

    def dot(a, b, dtype):
        return jnp.dot(a.astype(dtype), b.astype(dtype), preferred_element_type=jnp.float32)

    def dot_kernel(dtype, x_ref, w_ref, o_ref):
        o_ref[...] = dot(x_ref[...], w_ref[...], dtype)

    def layer_kernel(dtype, x_ref, w_ref, b_ref, o_ref):
        o_ref[...] = nn.gelu(dot(x_ref[...], w_ref[...], dtype) + b_ref[...][None, :])

    def ffn_kernel(dtype, x_ref, w1_ref, b1_ref, w2_ref, b2_ref, o_ref):
        y = ln(x_ref[...])
        acc = jnp.zeros((br, w), jnp.float32)
        for j in range(h // 32):
            cols = slice(32 * j, 32 * (j + 1))
            acc = acc + dot(nn.gelu(dot(y, w1_ref[:, cols], dtype) + b1_ref[cols][None, :]), w2_ref[cols, :], dtype)
        o_ref[...] = x_ref[...] + acc + b2_ref[...][None, :]

    cases = [
        ("xla_dot", jax.jit(lambda v, a: v @ a), (x, wsq), 2 * r * w * w, r * (w + w) * 4),
        ("xla_layer", jax.jit(lambda v, a, b: nn.gelu(v @ a + b)), (x, w1, b1), 2 * r * w * h, r * (w + h) * 4),
        ("xla_ffn", jax.jit(lambda v, a, b, c, d: v + nn.gelu(ln(v) @ a + b) @ c + d), (x, w1, b1, w2, b2),
         4 * r * w * h, r * 2 * w * 4),
    ]
    for name, dtype in (("", jnp.float32), ("_bf16", jnp.bfloat16)):
        cases += [
            ("dot" + name, call(functools.partial(dot_kernel, dtype), w, wsq), (x, wsq), 2 * r * w * w, r * 2 * w * 4),
            ("layer" + name, call(functools.partial(layer_kernel, dtype), h, w1, b1), (x, w1, b1),
             2 * r * w * h, r * (w + h) * 4),
            ("ffn" + name, call(functools.partial(ffn_kernel, dtype), w, w1, b1, w2, b2), (x, w1, b1, w2, b2),
             4 * r * w * h, r * 2 * w * 4),
        ]
    from jaxtouch.estimator import fused, hopper
    from jaxtouch.estimator.model import ModelConfig

    cfg = ModelConfig(grid_shape=(20, 20))                 # the shipped cloth architecture
    kw = iter(jax.random.split(ks[4], 16))
    vec = lambda n, scale=0.1, base=0.0: base + scale * jax.random.normal(next(kw), (n,))  # noqa: E731
    mat = lambda a, b: jax.random.normal(next(kw), (a, b)) / a ** 0.5  # noqa: E731
    tw = {"ln_s": vec(w, base=1.0), "ln_b": vec(w), "w1": w1, "b1": vec(h), "w2": w2, "b2": vec(w),
          "lnf_s": vec(w, base=1.0), "lnf_b": vec(w), "dw0": mat(w, w), "db0": vec(w), "dw1": mat(w, w),
          "db1": vec(w), "dw_out": jnp.pad(mat(w, 3), ((0, 0), (0, 13))), "db_out": jnp.pad(vec(3), (0, 13))}
    chain_flops = 2 * r * (2 * w * h + 2 * w * w + w * 3)
    cases += [
        ("xla_rows", jax.jit(lambda v, ww: fused._rows(cfg, ww, v)[:, :3]), (x, tw), chain_flops, r * (w + 3) * 4),
        ("hopper_rows", jax.jit(lambda v, ww: hopper.rows(
            v[None], *hopper.pack_weights(jax.tree.map(lambda a: a[None], ww)))[0, :, :3]), (x, tw),
         chain_flops, r * (w + 3) * 4),
        ("hopper_rows_exact", jax.jit(lambda v, ww: hopper.rows(
            v[None], *hopper.pack_weights(jax.tree.map(lambda a: a[None], ww)), approx_math=False)[0, :, :3]),
         (x, tw), chain_flops, r * (w + 3) * 4),
    ]
    print(f"device {jax.devices()[0].device_kind}; {r} rows, Pallas tiles {br} rows x {args.warps} warps, "
          f"{args.stages} stages")
    reference = {}
    for name, fn, a, flops, nbytes in cases:
        try:
            s = timed(fn, *a)
        except Exception as e:  # a kernel this card's Triton rejects
            print(f"{name:<17} failed: {type(e).__name__}: {str(e).splitlines()[0][:150]}")
            continue
        out = fn(*a)
        base = name.removeprefix("xla_").removeprefix("hopper_").removesuffix("_bf16").removesuffix("_exact")
        reference.setdefault(base, out)
        diff = float(jnp.max(jnp.abs(out - reference[base])))
        print(f"{name:<17} {s * 1e3:8.3f} ms  {flops / s / 1e12:7.1f} TFLOP/s  {nbytes / s / 1e9:7.1f} GB/s  "
              f"max |diff| vs XLA {diff:.1e}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
