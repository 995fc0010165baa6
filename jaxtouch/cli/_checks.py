"""Argument checks shared by the subcommands (not a subcommand itself: leading underscore).

Each raises `JaxtouchError` with a one-line message naming the flag, before any work starts,
so a bad flag never leaves a half-written output behind.
"""

from __future__ import annotations

from pathlib import Path

from jaxtouch.errors import JaxtouchError


def require_positive(args, *names: str) -> None:
    """Every `args.<name>` that is set (not None) is at least 1."""
    for name in names:
        value = getattr(args, name)
        if value is not None and value < 1:
            raise JaxtouchError(f"--{name.replace('_', '-')} must be at least 1, got {value}")


def refuse_existing(out: Path, overwrite: bool) -> None:
    """An existing output is replaced only with --overwrite."""
    if Path(out).exists() and not overwrite:
        raise JaxtouchError(f"{out} exists; pass --overwrite to replace it")


def object_dataset(args):
    """(path, Dataset) of `--data` (default: the shipped data/<object>.npz), which must hold `--object`."""
    from jaxtouch import data

    source = args.data if args.data is not None else data.dataset_path(args.object)
    dataset = data.load_dataset(source)
    if dataset.object != args.object:
        raise JaxtouchError(f"{source} holds {dataset.object!r} configurations, not {args.object!r}")
    return source, dataset
