"""`jaxtouch train-policy`: train the learned touch-acquisition policy of an object.

    jaxtouch train-policy --object cloth --out checkpoints/cloth/acquisition

Rolls the trained estimator out on the TRAIN split: round 0 touches at random, later
rounds are epsilon-greedy (epsilon 0.4) on the current network; at every step the EER
oracle scores every candidate and the network regresses onto those scores. The
checkpoint (config.json + orbax params/) is written atomically when training completes.
With --snapshot DIR the policy of the rounds completed so far is also written (atomically)
to DIR after every round, its config.json saying how many of the rounds it has seen: a job
cut off by a time limit keeps a usable, honestly labelled policy. With --state DIR the
whole training state (network, Adam state, collected states) is kept there after every round,
and a rerun of the same command resumes after the last completed round: a schedule longer than
one time-limited job is finished by running it again.
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

from jaxtouch.cli import _args
from jaxtouch.core.errors import JaxtouchError


def register(subparsers) -> None:
    p = subparsers.add_parser("train-policy", help="train the learned touch-acquisition policy",
                              description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    _args.add_object_arg(p, what="object to train for")
    p.add_argument("--out", required=True, type=Path, help="checkpoint directory to write")
    p.add_argument("--estimator", default=None,
                   help="estimator checkpoint directory or shipped name (default: the shipped <object> ensemble)")
    _args.add_data_arg(p)
    p.add_argument("--preset", default="default", help="training schedule preset: default (GPU) or tiny (CPU smoke)")
    p.add_argument("--rounds", type=int, default=None, help="collection rounds (default 4)")
    p.add_argument("--configs", type=int, default=None, help="training configurations rolled out per round (default 64)")
    p.add_argument("--steps", type=int, default=None, help="Adam steps after each round (default 600)")
    p.add_argument("--epsilon", type=float, default=None, help="exploration probability after round 0 (default 0.4)")
    p.add_argument("--budget", type=int, default=None, help="touches per collection rollout (default: largest budget)")
    p.add_argument("--rank-weight", type=float, default=None, help="weight of the listwise ranking loss (default 0)")
    p.add_argument("--hidden", default="64,64", help="hidden widths of the MLP, comma-separated (default 64,64)")
    p.add_argument("--local-variance", action="store_true", help="add the neighbourhood-smoothed variance feature")
    p.add_argument("--oracle-batch-size", type=int, default=None,
                   help="candidates the oracle reconstructs at once (default: all; bound it for memory)")
    p.add_argument("--oracle-candidates", type=int, default=None,
                   help="candidates the oracle scores per training state, drawn at random among the "
                        "untouched (default: all; fewer makes collection proportionally cheaper)")
    p.add_argument("--rollout-batch-size", type=int, default=None,
                   help="collection rollouts run at once (default 8)")
    p.add_argument("--oracle-draws", type=int, default=None,
                   help="noise draws D the expected oracle averages its targets over (default: oracle.DEFAULT_DRAWS)")
    p.add_argument("--oracle-variant", default=None, choices=("expected", "noise_free", "clairvoyant"),
                   help="the oracle that makes the targets (default: expected)")
    p.add_argument("--seed", type=int, default=0, help="seed of initialization, configuration draws and rollouts")
    p.add_argument("--snapshot", type=Path, default=None,
                   help="also write the policy after every round to this directory (replaced each round)")
    p.add_argument("--state", type=Path, default=None,
                   help="keep the whole training state in this directory after every round and resume from "
                        "it when it exists (same arguments)")
    p.add_argument("--no-augment-symmetry", action="store_true",
                   help="do not relabel collected configurations by random grid symmetries (on by default)")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --out checkpoint")
    _args.declare_outputs(p, out=_args.DIRECTORY, snapshot=_args.DIRECTORY, state=_args.DIRECTORY,
                          flags={"configs_per_round": "--configs", "steps_per_round": "--steps"})
    p.set_defaults(func=run)


def run(args) -> int:
    import time

    import jax

    from jaxtouch.active import acquisition
    from jaxtouch.cli._args import refuse_existing, require_positive
    from jaxtouch.core import data
    from jaxtouch.core.assets import display_path
    from jaxtouch.core.objects import get_object
    from jaxtouch.estimator import load as estimator

    spec = get_object(args.object)
    refuse_existing(args.out, args.overwrite)
    require_positive(args, "rounds", "configs", "steps", "budget", "oracle_batch_size", "rollout_batch_size",
                     "oracle_candidates", "oracle_draws")
    if args.epsilon is not None and not 0.0 <= args.epsilon <= 1.0:
        raise JaxtouchError(f"--epsilon must be in [0, 1], got {args.epsilon}")
    try:
        hidden = tuple(int(h) for h in args.hidden.split(",") if h.strip())
    except ValueError:
        raise JaxtouchError(f"--hidden must be comma-separated integers, got {args.hidden!r}") from None
    if not hidden or min(hidden) < 1:
        raise JaxtouchError(f"--hidden needs at least one positive width, got {args.hidden!r}")

    source = args.data if args.data is not None else data.dataset_path(args.object)
    dataset = data.load_dataset(source)
    if dataset.object != args.object:
        raise JaxtouchError(f"{source} holds {dataset.object!r} configurations, not {args.object!r}")
    est = estimator.load(args.estimator or args.object)
    if est.spec.name != spec.name:
        raise JaxtouchError(f"the estimator is for {est.spec.name!r}, not {spec.name!r}")
    train_set = dataset.train
    if len(train_set) == 0:
        raise JaxtouchError(f"{source} has no train split configurations")

    overrides = {k: v for k, v in {
        "rounds": args.rounds, "configs_per_round": args.configs, "steps_per_round": args.steps,
        "epsilon": args.epsilon, "budget": args.budget, "rank_weight": args.rank_weight,
        "oracle_batch_size": args.oracle_batch_size, "rollout_batch_size": args.rollout_batch_size,
        "oracle_candidates": args.oracle_candidates, "oracle_draws": args.oracle_draws,
        "oracle_variant": args.oracle_variant,
    }.items() if v is not None}
    if args.no_augment_symmetry:
        overrides["augment_symmetry"] = False
    schedule = dataclasses.replace(acquisition.train_preset(args.preset), **overrides)
    budget = schedule.budget or spec.max_budget
    if not spec.initial_touches < budget <= spec.n_vertices:
        raise JaxtouchError(f"--budget must be in ({spec.initial_touches}, {spec.n_vertices}], got {budget}")
    config = acquisition.AcquisitionConfig(hidden=hidden, local_variance=args.local_variance)

    print(f"training the {spec.name} acquisition on {len(train_set)} train configurations "
          f"({schedule.rounds} rounds x {min(schedule.configs_per_round, len(train_set))} rollouts of "
          f"{budget} touches, estimator {est.path}, device {jax.devices()[0].device_kind})", flush=True)
    if args.snapshot is not None and args.snapshot.resolve() == args.out.resolve():
        raise JaxtouchError("--snapshot must differ from --out")
    t0 = time.perf_counter()

    def meta(history, rounds_done):
        return {
            "object": spec.name,
            "estimator": display_path(est.path) if est.path is not None else str(args.estimator or args.object),
            "dataset": display_path(source),
            "train_configs": len(train_set),
            "train": dataclasses.asdict(schedule),
            "rounds_completed": rounds_done,
            "seed": args.seed,
            "wall_time_s": time.perf_counter() - t0,
            "device": jax.devices()[0].device_kind,
            "history": history,
        }

    def snapshot(rounds_done, params, history):
        acquisition.save(args.snapshot, params, config, meta(history, rounds_done))
        print(f"snapshot after round {rounds_done}/{schedule.rounds}: {args.snapshot}", flush=True)

    params, history = acquisition.train(
        spec, est.ensemble.belief, est.params, train_set.positions, config, schedule,
        jax.random.key(args.seed), log=lambda line: print(line, flush=True),
        on_round=snapshot if args.snapshot is not None else None, state=args.state,
    )
    info = meta(history, schedule.rounds)
    acquisition.save(args.out, params, config, info)
    mse = history["mse"]
    print(f"wrote {args.out}: regression loss {sum(mse[:10]) / 10:.3f} -> {sum(mse[-10:]) / 10:.3f}, "
          f"{info['wall_time_s']:.0f} s")
    return 0
