"""Options and loading shared by the robot-facing subcommands (reconstruct, next-touch,
render, view). Not a subcommand itself (leading underscore)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_model_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True,
                   help="shipped model name (cloth, rope, softbody, cloth/deepsets, ...) or a checkpoint directory")


def add_touches_args(p: argparse.ArgumentParser, required: bool = True) -> None:
    p.add_argument("--touches", type=Path, required=required,
                   help="touches file: CSV with header vertex,x,y,z (or i,x,y,z / i,j,x,y,z / i,j,k,x,y,z) or JSON")


def add_policy_args(p: argparse.ArgumentParser, default: str = "learned") -> None:
    from jaxtouch.robot import REAL_TOUCH_POLICIES

    p.add_argument("--policy", default=default, choices=REAL_TOUCH_POLICIES,
                   help=f"next-touch policy (default {default})")
    p.add_argument("--acquisition", type=Path, default=None,
                   help="learned-policy checkpoint directory (default: the shipped checkpoints/<object>/acquisition)")
    p.add_argument("--seed", type=int, default=0, help="PRNG seed for the random policy (default 0)")


def load_model_and_touches(args):
    """(estimator, TouchSet) from --model and --touches; JaxtouchError on any bad input."""
    import jaxtouch
    from jaxtouch.robot import read_touches

    estimator = jaxtouch.load(args.model)
    return estimator, read_touches(args.touches, estimator.spec)


def suggest(args, estimator, touches):
    """The Suggestion for --policy/--acquisition/--seed (key folded with the touch count)."""
    import jax

    from jaxtouch.robot import next_touch

    key = jax.random.fold_in(jax.random.key(args.seed), int(touches.counts.sum()))
    return next_touch(estimator, touches, args.policy, key=key, acquisition_path=args.acquisition)
