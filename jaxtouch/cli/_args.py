"""Arguments and checks shared by the subcommands (not a subcommand itself: leading underscore).

One place for the `--object`, `--data` and `--model` arguments and their checks, so every
subcommand names, documents and validates them the same way. Each check raises `JaxtouchError`
with a one-line message naming the flag, before any work starts, so a bad flag never leaves a
half-written output behind.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.objects import OBJECTS


def add_object_arg(p: argparse.ArgumentParser, *, objects=tuple(OBJECTS), default: str | None = None,
                   what: str = "object") -> None:
    """`--object`, one of `objects` (default every registered object); required unless `default`."""
    p.add_argument("--object", required=default is None, default=default, choices=list(objects),
                   help=f"{what}: {', '.join(objects)}" + (f" (default {default})" if default else ""))


def add_data_arg(p: argparse.ArgumentParser) -> None:
    """`--data`: a dataset file, defaulting to the object's shipped dataset."""
    p.add_argument("--data", type=Path, default=None, help="dataset .npz (default: the object's shipped dataset)")


FILE = "file"
DIRECTORY = "directory"


def declare_outputs(p: argparse.ArgumentParser, *, on_interrupt: str | None = None, flags: dict | None = None,
                    **outputs) -> None:
    """Tell the error boundary (`jaxtouch.cli.main`) what this subcommand writes, to check it first.

    Each keyword is an argument's dest and its kind: `FILE`, `DIRECTORY`, or a tuple of the
    file suffixes allowed (e.g. `(".npz",)`). `on_interrupt` is said after "interrupted" (e.g.
    how to resume); `flags` names flags spelled unlike their library argument
    (`{"learning_rate": "--lr"}`).
    """
    p.set_defaults(_outputs=outputs, _on_interrupt=on_interrupt, _flags=flags or {})


def check_up_front(args) -> None:
    """Before any work: every declared output path can be written, and `--seed` is in range.

    Raises:
      OutputError: an output that is a directory where a file goes (or the reverse), lies under
        a regular file, has a suffix the subcommand does not write, or cannot be created.
      ConfigError: a seed outside 0..2**32-1.
    """
    from jaxtouch.core.checks import check_seed
    from jaxtouch.core.fileio import check_output

    for dest, kind in (getattr(args, "_outputs", None) or {}).items():
        value = getattr(args, dest, None)
        if value is None:
            continue
        flag = "--" + dest.replace("_", "-")
        check_output(value, directory=kind == DIRECTORY, suffixes=kind if isinstance(kind, tuple) else None,
                     argument=flag)
    if getattr(args, "seed", None) is not None:
        check_seed(args.seed)


def require_positive(args, *names: str) -> None:
    """Every `args.<name>` that is set (not None) is an integer of at least 1 (the library's check)."""
    from jaxtouch.core.checks import check_positive

    for name in names:
        value = getattr(args, name)
        if value is not None:
            check_positive(value, "--" + name.replace("_", "-"), integer=True, minimum=1, inclusive=True)


def refuse_existing(out: Path, overwrite: bool) -> None:
    """An existing output is replaced only with --overwrite."""
    if Path(out).exists() and not overwrite:
        raise JaxtouchError(f"{out} exists; pass --overwrite to replace it")


def object_dataset(args):
    """(path, Dataset) of `--data` (default: the shipped data/<object>.npz), which must hold `--object`."""
    from jaxtouch.core import data

    source = args.data if args.data is not None else data.dataset_path(args.object)
    dataset = data.load_dataset(source)
    if dataset.object != args.object:
        raise JaxtouchError(f"{source} holds {dataset.object!r} configurations, not {args.object!r}")
    return source, dataset


def add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True,
                   help="shipped model name (cloth, rope, softbody, cloth/deepsets, ...) or a checkpoint directory")


def add_touches_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--touches", type=Path, required=required,
                   help="touches file: CSV with header vertex,x,y,z (or i,x,y,z / i,j,x,y,z / i,j,k,x,y,z) or JSON")


def add_policy_args(p: argparse.ArgumentParser, default: str = "learned") -> None:
    from jaxtouch.robot.decide import REAL_TOUCH_POLICIES

    p.add_argument("--policy", default=default, choices=REAL_TOUCH_POLICIES,
                   help=f"next-touch policy (default {default})")
    p.add_argument("--acquisition", type=Path, default=None,
                   help="learned-policy checkpoint directory (default: the shipped checkpoints/<object>/acquisition)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed for the random policy (default 0)")


def load_model_and_touches(args):
    """(estimator, TouchSet) from --model and --touches; JaxtouchError on any bad input."""
    import jaxtouch
    from jaxtouch.robot.touchfile import read_touches

    estimator = jaxtouch.load(args.model)
    return estimator, read_touches(args.touches, estimator.spec)


def suggest(args, estimator, touches):
    """The Suggestion for --policy/--acquisition/--seed (key folded with the touch count)."""
    import jax

    from jaxtouch.robot.decide import next_touch

    key = jax.random.fold_in(jax.random.key(args.seed), int(touches.counts.sum()))
    return next_touch(estimator, touches, args.policy, key=key, acquisition_path=args.acquisition)
