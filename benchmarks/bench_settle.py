"""Settled configurations per second: MJX-warp on the card vs C MuJoCo on one core and on all cores.

One run, one host, the same worlds (`sample_worlds`, seed 0, attempt 0 of slots 0, 1, ...), the
whole settle test (drop, crumple, settle, checks) for each object in turn:

- `mjx_cold`: MJX-warp, slots [0, W) in one batch: the first call, so Warp's kernels and XLA
  compile inside it (its wall time is reported, not used for the ratios);
- `mjx_warm`: MJX-warp again, slots [W, 2W): the same compiled program on fresh worlds;
- `mjx_stream`: MJX-warp's `run`, slots [2W, 2W + S*W) streamed through the same W slots (a slot
  whose world finishes takes the next one; `--stream-factor` S, default 3), what `jaxtouch
  simulate --backend mjx` does (its restart program compiled before the clock starts);
- `c_all_cores`: C MuJoCo on every core of the host (`simulate_c`, one thread per core, as
  `jaxtouch simulate --backend c --workers N`), slots [0, Nc);
- `c_1core`: C MuJoCo on one thread, slots [0, N1).

The C rows run first (short, nothing to compile), then the MJX-warp rows. `--set FIELD=VALUE`
overrides a `SimConfig` field (e.g. `--set mjx_iterations=50`), recorded under `overrides`.

Each row: worlds, settled, settle rate, wall seconds, settled configurations per second and
outcomes; the ratios compare the warm MJX-warp rows' settled/s (plain batch, streamed) with the
C rows'. On the slots
that both ran (MJX cold and C all-cores) the per-world agreement is reported too (which
worlds settled on both, on one only), since a settle rate is what the backends should share
(self-colliding cloth is chaotic: the same world can settle on one backend and not the other).

The JSON record (machine, GPU, date, versions, every row) is rewritten after every row, so a
call stopped at its time limit keeps what finished; `--budget-s` skips the rows that would not
fit. On the GPU host (after staging MuJoCo 4.2, see tools/gpu_host/sim_bench.sh):

    PYTHONPATH=/tmp/site:. python3 benchmarks/bench_settle.py --out $OUT/settle.json --budget-s 560

`--smoke` shortens every schedule to a few chunks (nothing physical is measured) to check the
script end to end on a CPU:

    PYTHONPATH=. python benchmarks/bench_settle.py --smoke --out /tmp/settle_smoke.json
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import time

import numpy as np

DEFAULTS = {  # object: (MJX worlds per batch, C worlds on all cores, C worlds on one core)
    "cloth": (256, 32, 6),
    "rope": (1024, 256, 32),
    "softbody": (256, 64, 8),
}
"""Sizes for a 16-core GPU host that fit one 10-minute call with a cold compile (~3 min for cloth)."""


def _sizes(text: str | None, default: dict) -> dict:
    out = dict(default)
    for item in (text or "").split(","):
        if item:
            name, value = item.split("=")
            out[name] = int(value)
    return out


def _override(cfg, items):
    """cfg with each FIELD=VALUE of `items` set, the value cast to the field's type."""
    changes = {}
    for item in items:
        field, sep, value = item.partition("=")
        if not sep or not hasattr(cfg, field):
            raise SystemExit(f"bench_settle: --set {item!r}: expected FIELD=VALUE with a SimConfig field")
        kind = type(getattr(cfg, field))
        try:
            changes[field] = kind(value) if kind is not bool else value.lower() in ("1", "true", "yes")
        except ValueError:
            raise SystemExit(f"bench_settle: --set {item!r}: {value!r} is not a {kind.__name__}") from None
    return cfg.replace(**changes)


def _row(codes, chunks, seconds, cfg) -> dict:
    from jaxtouch.sim import status

    codes = np.asarray(codes)
    ok = codes == status.OK
    return {
        "worlds": int(codes.size), "settled": int(ok.sum()), "settle_rate": float(ok.mean()),
        "seconds": float(seconds), "settled_per_s": float(ok.sum() / seconds),
        "worlds_per_s": float(codes.size / seconds),
        "mean_settle_s": float(np.mean(np.asarray(chunks)[ok]) * cfg.chunk_time) if ok.any() else None,
        "outcomes": {name: int(np.sum(codes == code)) for code, name in status.NAMES.items()},
    }


def _versions() -> dict:
    from importlib import metadata

    import jax
    import mujoco

    out = {"mujoco": mujoco.__version__, "jax": jax.__version__}
    for dist in ("mujoco-mjx", "warp-lang"):
        try:
            out[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            out[dist] = None
    return out


def _write(record: dict, path: str) -> None:
    """The JSON record, replaced atomically (a call stopped mid-row keeps the last one)."""
    from jaxtouch.core.fileio import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "w") as f:
            json.dump(record, f, indent=2)


def _print_summary(record: dict) -> None:
    """The side-by-side table of every object in `record`."""
    print(f"\nsettled configurations/s on {record['machine']} ({record['device']}, {record['cpu_count']} cores), "
          f"{record['date']}{' [SMOKE: not a measurement]' if record['smoke'] else ''}")
    print(f"{'object':9s} {'MJX-warp warm':>22s} {'MJX-warp streamed':>22s} {'C all cores':>22s} "
          f"{'C one core':>22s} {'MJX/C1':>8s} {'MJX/Call':>8s} {'str/C1':>8s} {'str/Call':>8s}")
    for name, res in record["results"].items():
        cells = []
        for row in ("mjx_warm", "mjx_stream", "c_all_cores", "c_1core"):
            r = res.get(row, {})
            cells.append(f"{r['settled_per_s']:8.3f}/s ({r['settle_rate']:4.0%})" if "settled_per_s" in r else "-")
        ratio = lambda k: f"{res[k]:8.3g}" if k in res else f"{'-':>8s}"  # noqa: E731
        print(f"{name:9s} " + " ".join(f"{c:>22s}" for c in cells) + " "
              + " ".join(ratio(f"{m}_over_{c}") for m in ("mjx_warm", "mjx_stream") for c in ("c_1core", "c_all_cores")))


def _one_process_per_object(args, objects) -> None:
    """Run each object in a process of its own and merge the records into `args.out`.

    On an H100 with MuJoCo Warp 1.20.1, the soft body's first MJX-warp batch after the rope's,
    in one process, failed in Warp's CUDA graph capture (CUDA error 901 while XLA unloaded the
    previous program's modules): a fresh process per object keeps the models apart.
    """
    import subprocess
    import sys

    start = time.perf_counter()
    record = None
    for name in objects:
        left = args.budget_s - (time.perf_counter() - start)
        part = f"{args.out}.{name}.part"
        cmd = [sys.executable, __file__, "--objects", name, "--out", part, "--budget-s", f"{left:.0f}",
               "--workers", str(args.workers)]
        for flag, value in (("--mjx-worlds", args.mjx_worlds), ("--c-worlds", args.c_worlds),
                            ("--c1-worlds", args.c1_worlds)):
            if value:
                cmd += [flag, value]
        for item in args.set:
            cmd += ["--set", item]
        if args.smoke:
            cmd.append("--smoke")
        rc = subprocess.run(cmd).returncode
        if os.path.isfile(part):
            with open(part) as f:
                child = json.load(f)
            os.remove(part)
            if record is None:
                record = dict(child, results={})
            record["results"].update(child["results"])
        if rc != 0:
            print(f"{name}: its process exited {rc}; its finished rows are kept", flush=True)
            if record is not None:
                record["results"].setdefault(name, {})["error"] = f"process exited {rc}"
        if record is not None:
            _write(record, args.out)
    if record is None:
        raise SystemExit("bench_settle: no object produced a record")
    _print_summary(record)
    print(f"wrote {args.out}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--objects", default="cloth,rope,softbody")
    parser.add_argument("--mjx-worlds", help="per object, e.g. cloth=256,rope=1024 (default: DEFAULTS)")
    parser.add_argument("--c-worlds", help="C worlds on all cores, per object, e.g. cloth=32")
    parser.add_argument("--c1-worlds", help="C worlds on one core, per object, e.g. cloth=6")
    parser.add_argument("--stream-factor", type=int, default=3,
                        help="the streamed row runs this many batches' worth of worlds through one batch (0: skip it)")
    parser.add_argument("--workers", type=int, default=os.cpu_count(), help="threads of the all-cores C row")
    parser.add_argument("--budget-s", type=float, default=560.0, help="skip rows that would end after this")
    parser.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                        help="override a SimConfig field of every object, e.g. mjx_iterations=50 (repeatable)")
    parser.add_argument("--smoke", action="store_true", help="a few chunks per world, 2 worlds: a CPU check of the script")
    parser.add_argument("--out", required=True, help="JSON record, rewritten after every row")
    args = parser.parse_args()
    objects = [o for o in args.objects.split(",") if o]
    if len(objects) > 1:
        return _one_process_per_object(args, objects)
    start = time.perf_counter()

    import jax

    from jaxtouch.sim import build_scene, get_sim_config, sample_worlds
    from jaxtouch.sim.backend_c import simulate_c
    from jaxtouch.sim.backend_mjx import MjxRunner

    smoke_sizes = {k: (2, 2, 1) for k in DEFAULTS}
    base = smoke_sizes if args.smoke else DEFAULTS
    mjx_n = _sizes(args.mjx_worlds, {k: v[0] for k, v in base.items()})
    c_n = _sizes(args.c_worlds, {k: v[1] for k, v in base.items()})
    c1_n = _sizes(args.c1_worlds, {k: v[2] for k, v in base.items()})
    device = jax.devices()[0]
    record = {
        "benchmark": "bench_settle", "machine": platform.node(),
        "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
        "device": f"{device.platform}: {device.device_kind}", "cpu_count": os.cpu_count(),
        "workers": args.workers, "load_avg_1min": os.getloadavg()[0], "versions": _versions(),
        "smoke": bool(args.smoke), "overrides": list(args.set), "results": {},
    }

    def save():
        _write(record, args.out)

    def left() -> float:
        return args.budget_s - (time.perf_counter() - start)

    save()
    for name in objects:
        cfg = _override(get_sim_config(name), args.set)
        if args.smoke:
            cfg = cfg.replace(crumple_time=4 * cfg.chunk_time, max_time=8 * cfg.chunk_time, settle_chunks=2,
                              settle_speed=10.0)
        scene = build_scene(cfg)
        w, nc, n1 = mjx_n[name], c_n[name], c1_n[name]
        total = (2 + args.stream_factor) * w
        params = sample_worlds(cfg, scene.rest_positions, 0, np.arange(total), np.zeros(total, np.int64))
        part = lambda a, b: jax.tree_util.tree_map(lambda x: x[a:b], params)  # noqa: E731
        res = record["results"].setdefault(name, {"config": cfg.to_dict()})
        codes_by = {}

        def run(row, fn, worlds, estimate):
            if left() < estimate:
                res[row] = {"skipped": f"{left():.0f} s left, about {estimate:.0f} s needed"}
                print(f"{name:9s} {row:12s} skipped ({res[row]['skipped']})", flush=True)
                save()
                return
            t = time.perf_counter()
            codes, chunks = fn()
            res[row] = _row(codes, chunks, time.perf_counter() - t, cfg)
            codes_by[row] = np.asarray(codes)
            r = res[row]
            print(f"{name:9s} {row:12s} {r['settled']:5d}/{r['worlds']:<5d} settled ({r['settle_rate']:.0%}) "
                  f"in {r['seconds']:7.1f} s: {r['settled_per_s']:8.3f} settled/s", flush=True)
            save()

        # C first: short, nothing to compile, so a cut-off call still has the reference rows
        c_est = lambda n, k: 0 if args.smoke else n / k * {"cloth": 8.0, "rope": 0.3, "softbody": 2.0}.get(name, 5.0)  # noqa: E731
        run("c_all_cores", lambda: simulate_c(scene, part(0, nc), workers=args.workers)[1:], nc,
            c_est(nc, max(1, min(args.workers, nc))))
        run("c_1core", lambda: simulate_c(scene, part(0, n1), workers=1)[1:], n1, c_est(n1, 1))
        runner = MjxRunner(scene, batch_size=w)
        est = {"cloth": 240, "rope": 40, "softbody": 90}.get(name, 120) if not args.smoke else 0
        run("mjx_cold", lambda: runner.run_batch(part(0, w))[1:], w, est)
        if "mjx_cold" in codes_by:
            warm_est = res["mjx_cold"]["seconds"] * 0.3 if not args.smoke else 0
            run("mjx_warm", lambda: runner.run_batch(part(w, 2 * w))[1:], w, warm_est)
            if args.stream_factor > 0:
                k = args.stream_factor * w
                runner.warm_up(part(2 * w, 2 * w + k))      # its restart program, compiled untimed
                # a plain batch's time per batch of worlds (3 x 1,024 cloth worlds took 254 s, one
                # batch 81 s, on an H100)
                per_batch = res.get("mjx_warm", {}).get("seconds", warm_est)
                run("mjx_stream", lambda: runner.run(part(2 * w, 2 * w + k))[1:], k, per_batch * args.stream_factor)

        for mjx_row in ("mjx_warm", "mjx_stream"):
            m = res.get(mjx_row, {})
            for row in ("c_1core", "c_all_cores"):
                c = res.get(row, {})
                if m.get("settled_per_s") and c.get("settled_per_s"):
                    res[f"{mjx_row}_over_{row}"] = m["settled_per_s"] / c["settled_per_s"]
        if "mjx_cold" in codes_by and "c_all_cores" in codes_by:
            k = min(w, nc)
            from jaxtouch.sim import status

            a, b = codes_by["mjx_cold"][:k] == status.OK, codes_by["c_all_cores"][:k] == status.OK
            res["same_worlds"] = {"worlds": int(k), "mjx_settled": int(a.sum()), "c_settled": int(b.sum()),
                                  "both": int((a & b).sum()), "mjx_only": int((a & ~b).sum()),
                                  "c_only": int((~a & b).sum())}
        save()

    _print_summary(record)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
