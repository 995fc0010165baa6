"""`jaxtouch reproduce`: run every experiment of the paper and write DIR/REPORT.md.

The run is a list of named parts, run in order:

| part | what | writes |
|---|---|---|
| train-<object>[-deepsets], baselines-<object>, acquisition-<object> | (presets that train) the models | DIR/checkpoints/... |
| table1, ablation, softbody | estimation experiments | DIR/<name>.json, .csv |
| active_cloth, active_rope, active_softbody | active sensing, every policy | DIR/<name>.json, .csv, .npz |
| occlusion | gains per severity third (from the active .npz) | DIR/occlusion.json, .csv |
| sensitivity | Table II's policies with 3 / 5 initial touches and sigma at 1 / 2 % of the extent | DIR/sensitivity.json, .csv |
| robustness | the held-out scene family and the grid symmetries, per object (not in the paper) | DIR/robustness.json, .csv |
| qualitative | the figure (a) reconstructions | DIR/qualitative.json, .npz |
| figures | the PNGs (reads results only) | DIR/figures/*.png |
| report | REPORT.md (reads results only) | DIR/REPORT.md |

A part whose output exists and was made by the same preset is skipped (`force` reruns
it), so an interrupted run continues where it stopped; the active-sensing rollouts are
also saved chunk by chunk under DIR/.partial/, so even one long policy resumes. With a
time limit, no new chunk or part starts after it: the run stops cleanly and the same
command continues it.

Example (the experiment parts of the "quick" preset, then the whole run: about 7 minutes on
a 2-core CPU, writing results/quick, so not run here):
    >>> from jaxtouch.experiments.presets import get_preset
    >>> config = get_preset("quick")
    >>> [part.name for part in select(build_parts(config), ["experiment"])]  # doctest: +NORMALIZE_WHITESPACE
    ['table1', 'ablation', 'softbody', 'active_cloth', 'active_rope', 'active_softbody',
     'occlusion', 'sensitivity', 'robustness', 'qualitative', 'vision']
    >>> reproduce(config, "results/quick")        # doctest: +SKIP
"""

from __future__ import annotations

import dataclasses
import os
import time
from pathlib import Path
from typing import Callable, Sequence

from jaxtouch.core.errors import JaxtouchError, UnknownNameError
from jaxtouch.experiments.presets import ReproduceConfig
from jaxtouch.experiments.results import machine

OBJECTS = ("cloth", "rope", "softbody")


from jaxtouch.experiments.assets import TimeLimitReached as Incomplete  # noqa: E402


@dataclasses.dataclass(frozen=True)
class Part:
    """One named step of the reproduction."""

    name: str
    group: str
    """'train', 'experiment' or 'output' (selectable as a whole with --only)."""
    run: Callable
    """run(ctx) does the work."""
    done: Callable
    """done(ctx) -> bool: the output is there (and current)."""


class Context:
    """What the parts share: the preset, the output dir, the assets, the clock."""

    def __init__(self, config: ReproduceConfig, out_dir: Path, deadline: float | None, log):
        from jaxtouch.experiments.assets import Assets

        self.config = config
        self.out_dir = out_dir
        self.deadline = deadline
        self.start = time.perf_counter()
        self._log = log
        self.assets = Assets(config, out_dir, log=self.log)
        self.assets.deadline = deadline

    def log(self, line: str) -> None:
        self._log(f"[{time.perf_counter() - self.start:7.1f}s] {line}")

    def check_time(self) -> None:
        if self.deadline is not None and time.time() > self.deadline:
            raise Incomplete("time limit reached")


def _experiment(name: str, fn: Callable, raw: bool = False) -> Part:
    from jaxtouch.experiments import results

    def run(ctx: Context):
        t0 = time.perf_counter()
        out = fn(ctx.assets)
        payload, rows = out[0], out[1]
        payload = {**payload, "seconds": round(time.perf_counter() - t0, 2), "machine": machine()}
        if raw:
            from jaxtouch.experiments.active import save_raw

            save_raw(ctx.out_dir / f"{name}.npz", out[2])
        results.write_result(ctx.out_dir, name, payload, rows, preset=ctx.config.name)

    def done(ctx: Context):
        current = results.is_current(ctx.out_dir, name, ctx.config.name)
        return current and (not raw or (ctx.out_dir / f"{name}.npz").is_file())

    return Part(name, "experiment", run, done)


def _train_parts(config: ReproduceConfig) -> list[Part]:
    parts = []
    for obj in OBJECTS:
        archs = ("xattn", "deepsets") if obj == "cloth" else ("xattn",)
        for arch in archs:
            suffix = "" if arch == "xattn" else f"-{arch}"
            parts.append(Part(
                f"train-{obj}{suffix}", "train",
                run=lambda ctx, o=obj, a=arch: ctx.assets.estimator(o, a),
                done=lambda ctx, o=obj, a=arch: (ctx.assets.checkpoint_root / o / a / "config.json").is_file()))
        parts.append(Part(
            f"baselines-{obj}", "train", run=lambda ctx, o=obj: ctx.assets.baselines(o),
            done=lambda ctx, o=obj: (ctx.assets.checkpoint_root / o / "baselines.json").is_file()))
        if obj in config.active_objects and "learned" in config.policies:
            parts.append(Part(
                f"acquisition-{obj}", "train", run=lambda ctx, o=obj: ctx.assets.acquisition_path(o),
                done=lambda ctx, o=obj: (ctx.assets.checkpoint_root / o / "acquisition" / "config.json").is_file()))
    return parts


def build_parts(config: ReproduceConfig) -> list[Part]:
    """Every part of a reproduction under `config`, in run order."""
    from jaxtouch.experiments import active, estimation, occlusion, qualitative

    parts = _train_parts(config) if config.train else []
    parts += [
        _experiment("table1", estimation.run_table1),
        _experiment("ablation", estimation.run_ablation),
        _experiment("softbody", estimation.run_softbody),
    ]
    for obj in config.active_objects:
        parts.append(_experiment(f"active_{obj}", lambda a, o=obj: active.run_active(a, o), raw=True))
    parts.append(_experiment("occlusion", lambda a: occlusion.run_occlusion(a, config.occlusion_objects)))
    if config.sensitivity:
        from jaxtouch.experiments import sensitivity

        parts.append(_experiment("sensitivity", sensitivity.run_sensitivity))
    if config.robustness:
        from jaxtouch.experiments import robustness

        parts.append(_experiment("robustness", robustness.run_robustness))
    if "learned" in config.policies:
        parts.append(_experiment("qualitative", lambda a: qualitative.run_qualitative(a, "cloth", 2), raw=True))
    if config.vision:
        parts.append(_experiment("vision", _run_vision))
    parts.append(Part("figures", "output", run=make_figures, done=lambda ctx: False))
    parts.append(Part("report", "output", run=lambda ctx: write(ctx), done=lambda ctx: False))
    return parts


def _run_vision(assets):
    """The vision-available experiment (its own module, `jaxtouch.experiments.vision`)."""
    from jaxtouch.experiments import vision

    return vision.run_vision(assets, "cloth")


def make_figures(ctx: Context) -> list[Path]:
    """Draw every figure whose results exist (reads results only)."""
    import numpy as np

    from jaxtouch.core.objects import get_object
    from jaxtouch.experiments import figures
    from jaxtouch.experiments.results import maybe_read

    out = ctx.out_dir / "figures"
    made = [figures.active_budget({o: maybe_read(ctx.out_dir, f"active_{o}") for o in OBJECTS},
                                  out / "active_budget.png"),
            figures.occlusion(maybe_read(ctx.out_dir, "occlusion"), out / "occlusion.png")]
    q = ctx.out_dir / "qualitative.npz"
    if q.is_file():
        with np.load(q) as z:
            made.append(figures.qualitative({k: z[k] for k in z.files}, get_object("cloth").grid_shape,
                                            out / "qualitative.png"))
    ctx.log("figures: " + ", ".join(p.name for p in made))
    return made


def _out_of_memory(error: BaseException) -> bool:
    """Whether `error` is XLA failing to allocate device (or host) memory."""
    import jax

    return isinstance(error, jax.errors.JaxRuntimeError) and "RESOURCE_EXHAUSTED" in str(error)


def write(ctx: Context) -> Path:
    from jaxtouch.experiments.report import write_report

    path = write_report(ctx.out_dir, {"command": f"jaxtouch reproduce --preset {ctx.config.name}",
                                      "machine": machine(), "wall_s": time.perf_counter() - ctx.start})
    ctx.log(f"report: {path}")
    return path


def select(parts: Sequence[Part], only: Sequence[str] | None) -> list[Part]:
    """The parts named in `only` (part names or groups 'train', 'experiment', 'output'), in run order."""
    if not only:
        return list(parts)
    names = {p.name for p in parts} | {p.group for p in parts}
    unknown = [n for n in only if n not in names]
    if unknown:
        raise UnknownNameError(f"unknown part {unknown[0]!r}; parts: {', '.join(p.name for p in parts)} "
                               f"(or groups train, experiment, output)")
    return [p for p in parts if p.name in only or p.group in only]


def reproduce(config: ReproduceConfig, out_dir: str | os.PathLike, *, only: Sequence[str] | None = None,
              force: bool = False, time_limit_s: float | None = None, log=print) -> Path | None:
    """Run the selected parts of the reproduction and (re)write the report.

    Args:
      config: the preset.
      out_dir: results directory (created).
      only: part names or groups to run; None runs all. The report is always rewritten
        from the results present, unless `only` excludes it explicitly by naming parts.
      force: rerun parts whose output already exists.
      time_limit_s: stop before starting new work after this many seconds; raises
        `Incomplete` (the CLI exits with status 3), and the same command continues.
      log: progress lines.

    Returns:
      The REPORT.md path if the report was written.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    deadline = None if time_limit_s is None else time.time() + time_limit_s
    ctx = Context(config, out_dir, deadline, log)
    parts = build_parts(config)
    chosen = select(parts, only)
    ctx.log(f"reproduce --preset {config.name} --out {out_dir}: {len(chosen)} parts "
            f"({', '.join(p.name for p in chosen)})")
    report = None
    failed: list[str] = []
    try:
        for i, part in enumerate(chosen, 1):
            if not force and part.done(ctx):
                ctx.log(f"({i}/{len(chosen)}) {part.name}: done already, skipped")
                continue
            ctx.check_time()
            t0 = time.perf_counter()
            ctx.log(f"({i}/{len(chosen)}) {part.name} ...")
            try:
                result = part.run(ctx)
            except JaxtouchError as e:
                # A missing input (e.g. a dataset or checkpoint not shipped yet) fails this
                # part only; the others run and the report marks what is missing.
                failed.append(f"{part.name} ({e})")
                ctx.log(f"({i}/{len(chosen)}) {part.name}: FAILED: {e}")
                continue
            except Exception as e:
                if not _out_of_memory(e):
                    raise
                # Stops the run (the next parts would run out too): one line, finished chunks kept.
                raise JaxtouchError(
                    f"{part.name}: the device ran out of memory ({str(e).splitlines()[0][:100]}); the "
                    f"'{config.name}' preset's batches need more than this machine has: run it on a larger "
                    f"GPU or use --preset quick; finished chunks are kept, so the same command continues") from None
            if part.name == "report":
                report = result
            ctx.log(f"({i}/{len(chosen)}) {part.name}: finished in {time.perf_counter() - t0:.1f}s")
    except Incomplete as e:
        ctx.log(f"time limit reached ({e}): stopped cleanly; rerun the same command to continue")
        write(ctx)
        raise
    if failed:
        raise JaxtouchError(f"{len(failed)} part(s) failed: " + "; ".join(failed))
    return report


def reproduce_cli(preset: str, out: str, only: str | None, force: bool, time_limit_min: float | None) -> int:
    from jaxtouch.experiments.presets import get_preset

    config = get_preset(preset)
    only_list = [s.strip() for s in only.split(",") if s.strip()] if only else None
    try:
        reproduce(config, out, only=only_list, force=force,
                  time_limit_s=None if time_limit_min is None else 60.0 * time_limit_min)
    except Incomplete:
        return 3
    except FileNotFoundError as e:
        raise JaxtouchError(f"missing file: {e.filename}") from None
    return 0


def script_main(parts: Sequence[str], argv: Sequence[str] | None, description: str) -> int:
    """Entry point of the thin scripts in experiments/: run `parts` of a preset.

    `python experiments/table1.py --preset quick --out results/quick` is the same as
    `jaxtouch reproduce --preset quick --out results/quick --only table1`.
    """
    import argparse
    import sys

    from jaxtouch.core.errors import JaxtouchError

    parser = argparse.ArgumentParser(description=description, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--preset", default="quick", help="tiny, quick or paper")
    parser.add_argument("--out", default="results", help="results directory")
    parser.add_argument("--force", action="store_true", help="recompute even if the result exists")
    args = parser.parse_args(argv)
    try:
        return reproduce_cli(args.preset, args.out, ",".join(parts), args.force, None)
    except JaxtouchError as e:
        print(f"jaxtouch: error: {e}", file=sys.stderr)
        return 2
