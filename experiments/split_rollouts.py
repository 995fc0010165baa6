"""One piece of a `paper` run split across machines: train a model or roll out some policies.

    python experiments/split_rollouts.py --out DIR [--preset paper] [--time-limit MIN] STEP ...

STEP is one of
  train:PART          a training part of `jaxtouch reproduce --list` (e.g. train:acquisition-cloth)
  active:OBJ:P1+P2    roll out policies P1, P2 of active sensing on OBJ into DIR/.partial/
  vision:P1+P2        the same for the vision experiment ('vision:' alone trains its ensemble)
  sensitivity:OBJ:P1+P2  the same for every regime of the sensitivity table on OBJ

Rollouts go to the same chunk caches `jaxtouch reproduce` reads, so after the pieces (the
exact oracles on a GPU, the cheap policies on a CPU) a plain `jaxtouch reproduce --preset paper
--out DIR` assembles every result without recomputing a cached rollout. Exit 3: the time limit
stopped a step cleanly (its finished chunks kept); rerun to continue.
"""

from __future__ import annotations

import argparse
import sys
import time


def policy_list(text: str) -> tuple[str, ...]:
    """'P1+P2' -> ('P1', 'P2'); '' -> () (a step that rolls out nothing)."""
    return tuple(n for n in text.split("+") if n)


def main(argv=None) -> int:
    from jaxtouch.core.errors import JaxtouchError
    from jaxtouch.experiments import active, vision
    from jaxtouch.experiments.assets import TimeLimitReached
    from jaxtouch.experiments.presets import get_preset
    from jaxtouch.experiments.reproduce import reproduce

    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True)
    parser.add_argument("--preset", default="paper")
    parser.add_argument("--time-limit", type=float, default=None, help="minutes; no new work starts after it")
    parser.add_argument("steps", nargs="+")
    args = parser.parse_args(argv)
    start = time.time()
    deadline = None if args.time_limit is None else start + 60.0 * args.time_limit
    config = get_preset(args.preset)

    def log(line: str) -> None:
        print(f"[{time.time() - start:7.1f}s] {line}", flush=True)

    from jaxtouch.experiments.assets import Assets

    assets = Assets(config, args.out, log=log)
    assets.deadline = deadline
    try:
        for step in args.steps:
            kind, _, rest = step.partition(":")
            if deadline is not None and time.time() > deadline:
                raise TimeLimitReached(f"before {step}")
            log(f"step {step} ...")
            t0 = time.time()
            if kind == "train":
                reproduce(config, args.out, only=[rest], log=log,
                          time_limit_s=None if deadline is None else deadline - time.time())
            elif kind == "active":
                obj, _, names = rest.partition(":")
                active.run_active(assets, obj, rollouts_only=policy_list(names))
            elif kind == "sensitivity":
                from jaxtouch.experiments import sensitivity

                obj, _, names = rest.partition(":")
                sensitivity.run_sensitivity(assets, objects=(obj,), rollouts_only=policy_list(names))
            elif kind == "vision":
                vision.run_vision(assets, "cloth", rollouts_only=policy_list(rest))
            else:
                raise JaxtouchError(f"unknown step {step!r}: train:PART, active:OBJ:P1+P2, "
                                    f"sensitivity:OBJ:P1+P2 or vision:P1+P2")
            log(f"step {step} finished in {time.time() - t0:.1f}s")
    except TimeLimitReached as e:
        log(f"time limit reached ({e}): stopped cleanly; rerun to continue")
        return 3
    except JaxtouchError as e:
        print(f"split_rollouts: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
