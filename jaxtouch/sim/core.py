"""`simulate`: sample worlds, run them on a backend, reject failures, score and package.

The loop is the same for every object and backend:

1. every configuration slot i gets attempt 0's key, fold_in(fold_in(seed, i), 0);
2. all pending worlds are sampled (one vmapped, jitted call) and simulated as a batch;
3. worlds that blew up, escaped, overflowed a buffer or did not settle are counted and their
   slots get the next attempt's key; repeat until every slot holds a settled world;
4. severity (occluded fraction) and area ratio are computed for the batch, the split is drawn,
   and a `jaxtouch.core.data.Dataset` comes back.

The result depends only on (object, n, seed, backend, config) and the MuJoCo stack; what a
seed guarantees per backend (C: bit-identical; MJX-warp on a GPU: not bit-deterministic) is
stored in the dataset's `determinism`, and backend, device and versions in its `provenance`.
"""

from __future__ import annotations

import dataclasses
import functools
import numbers
import os
from collections import Counter

import numpy as np

from jaxtouch.core import interrupts
from jaxtouch.core.checks import check_seed
from jaxtouch.core.data import DETERMINISM, Dataset, split_labels
from jaxtouch.core.errors import JaxtouchError
from jaxtouch.core.objects import get_object
from jaxtouch.sim import status
from jaxtouch.sim.config import OBSTACLE_NAMES, SimConfig, get_sim_config
from jaxtouch.sim.scenes import build_scene

BACKENDS = ("auto", "mjx", "c")


class SimulationError(JaxtouchError):
    """Bad simulation request, or worlds that keep failing."""


def resolve_backend(backend: str) -> str:
    """'auto' means MJX-warp where JAX sees a GPU and C MuJoCo otherwise."""
    if backend not in BACKENDS:
        raise SimulationError(f"unknown backend {backend!r}; use one of {', '.join(BACKENDS)}")
    if backend != "auto":
        return backend
    import jax

    return "mjx" if any(d.platform == "gpu" for d in jax.devices()) else "c"


@functools.lru_cache(maxsize=8)
def _sampler(cfg: SimConfig, rest_bytes: bytes):
    import jax

    from jaxtouch.sim.families import sample_world

    rest = np.frombuffer(rest_bytes, np.float64).reshape(-1, 3)
    return jax.jit(lambda k: sample_world(k, cfg, rest))


def resolve_families(cfg: SimConfig, families=None) -> SimConfig:
    """The config whose `families` mixture a simulate call draws from.

    Args:
      cfg: the simulation config; without `families`, its own mixture, which must not name a
        held-out family (`cfg.heldout_families`).
      families: family names (equal weights), or a {name: weight} mapping, to draw from
        instead; held-out families are allowed here (that is how their test sets are made).

    Raises:
      SimulationError: an unknown family, a held-out family in the training mixture, or a
        weight that is negative or all zero.
    """
    from jaxtouch.sim.families import FAMILY_NAMES

    if families is not None:
        if isinstance(families, str):
            families = (families,)
        mixture = tuple(families.items()) if hasattr(families, "items") else tuple((f, 1.0) for f in families)
        if not mixture:
            raise SimulationError("no scene family given")
    else:
        mixture = cfg.families
        leaked = sorted({n for n, _ in mixture} & set(cfg.heldout_families))
        if leaked:
            raise SimulationError(f"the training mixture names held-out families {leaked}; a held-out family "
                                  f"is generated only on request (families=..., --family)")
    for name, weight in mixture:
        if name not in FAMILY_NAMES:
            raise SimulationError(f"unknown scene family {name!r}; known: {', '.join(FAMILY_NAMES)}")
        if not np.isfinite(weight) or weight < 0:
            raise SimulationError(f"family weight of {name!r} must be a finite number >= 0, got {weight}")
    if sum(w for _, w in mixture) <= 0:
        raise SimulationError("the family weights sum to zero")
    names = [n for n, _ in mixture]
    if len(set(names)) != len(names):
        raise SimulationError(f"a scene family is named twice: {names}")
    return cfg.replace(families=tuple((n, float(w)) for n, w in mixture if w > 0))


def sample_worlds(cfg: SimConfig, rest: np.ndarray, seed: int, slots, attempts):
    """WorldParams (numpy, leading axis = world) of the given (slot, attempt) pairs, drawn from
    `cfg.families` (held-out families included if the config names them).

    Each world is drawn by its own call of one compiled single-world sampler, so its params
    are a function of (seed, slot, attempt) alone, to the bit: a vmapped sampler's floats
    depend on the batch's size in the last bit (XLA picks other kernels), which would make a
    `--slots` piece or a retry round differ from the same world drawn in another batch. One
    compile serves every batch size; a warm draw takes well under a millisecond."""
    import jax

    from jaxtouch.sim.randomize import world_keys

    keys = world_keys(seed, np.asarray(slots), np.asarray(attempts))
    one = _sampler(cfg, np.ascontiguousarray(rest, np.float64).tobytes())
    worlds = jax.device_get([one(k) for k in keys])
    return jax.tree_util.tree_map(
        lambda *rows: np.stack(rows).astype(np.float64 if rows[0].dtype.kind == "f" else rows[0].dtype), *worlds)


def _version(dist: str) -> str:
    from importlib import metadata

    try:
        return metadata.version(dist)
    except metadata.PackageNotFoundError:
        return ""


def provenance(backend: str, device: str = "cpu") -> dict:
    """What made a dataset: backend, device and the versions of the physics stack.

    `device` is the JAX platform and kind MJX-warp ran on ('gpu: NVIDIA H200', 'cpu: cpu'); C
    MuJoCo always runs on the CPU ('cpu').
    """
    import jax
    import mujoco

    out = {"backend": backend, "device": device, "mujoco": mujoco.__version__,
           "mujoco_mjx": _version("mujoco-mjx"), "jax": jax.__version__}
    if backend == "mjx":
        import warp

        out["warp_lang"] = warp.__version__
    return out


def determinism(backend: str, device: str = "cpu") -> str:
    """What a seed guarantees for datasets made on this backend and device (`data.DETERMINISM`)."""
    if backend == "c":
        return DETERMINISM["c"]
    return DETERMINISM["mjx-cpu" if device.split(":")[0] == "cpu" else "mjx-gpu"]


@dataclasses.dataclass
class SimReport:
    """What happened during a simulate call."""

    n_rejected: int = 0
    """Worlds rejected and replaced."""
    reasons: Counter = dataclasses.field(default_factory=Counter)
    """Rejections by reason ('unstable', 'escaped', 'overflow', 'unsettled')."""
    mean_chunks: float = 0.0
    """Mean control chunks simulated per accepted world."""


def _plan_attempts(pending: np.ndarray, attempts: np.ndarray, capacity: int):
    """(slot, attempt) pairs filling `capacity` worlds: each pending slot's next attempt, then
    its following attempts round-robin.

    Taking, per slot, the lowest successful attempt gives exactly the result of trying the
    attempts one at a time, so filling a padded MJX batch with spare attempts changes nothing
    but the number of rounds.
    """
    k = np.arange(max(capacity, pending.size))
    slots = pending[k % pending.size]
    return slots, attempts[slots] + k // pending.size


def simulate(
    object_name: str,
    n: int,
    seed: int = 0,
    backend: str = "auto",
    *,
    slots: tuple[int, int] | None = None,
    workers: int | None = None,
    batch_size: int = 256,
    test_fraction: float = 0.2,
    config: SimConfig | None = None,
    progress=None,
    report: SimReport | None = None,
    log=None,
    mesh=None,
    families=None,
) -> Dataset:
    """Simulate n settled configurations of an object (or the slots [a, b) of them).

    Configuration slot i is the first settled world among the attempts
    fold_in(fold_in(seed, i), 0), fold_in(..., 1), ...; so a dataset generated in pieces
    (`slots`) and merged (`jaxtouch.sim.merge_datasets`) equals the one-run dataset.

    Args:
      object_name: 'rope', 'cloth' or 'softbody'.
      n: number of configurations of the whole dataset (it fixes the train/test split).
      seed: the dataset seed; the result is deterministic for (seed, backend).
      backend: 'c' (C MuJoCo, threads), 'mjx' (MJX with impl='warp'), or 'auto'.
      slots: optional (a, b): simulate only configurations a..b-1 of the n.
      workers: C backend threads (default: all CPU cores).
      batch_size: MJX worlds per compiled batch.
      test_fraction: share of configurations labelled 'test'.
      config: simulation parameters (default: the object's preset).
      progress: optional callable(k) told each time k worlds finish (accepted or not).
      report: optional SimReport filled with rejection counts.
      log: optional callable(str) for per-batch progress lines of the MJX backend.
      mesh: MJX backend: devices to split each world batch over (`jaxtouch.core.sharding.make_mesh`);
        None or one device runs the plain single-device program. The result does not depend
        on it beyond float noise (each world's kernels are the same on every device).
      families: scene families to draw the worlds from instead of the config's training
        mixture: names (equal weights) or {name: weight}; e.g. ('edge',) for a test set of a
        held-out family. The family of each configuration is recorded in `Dataset.family`.

    Returns:
      The dataset; its `n_rejected` counts replaced worlds.
    """
    spec = get_object(object_name)
    cfg = resolve_families(config or get_sim_config(object_name), families)
    if isinstance(n, bool) or not isinstance(n, numbers.Integral) or n < 1:
        raise SimulationError(f"n must be an integer of at least 1, got {n!r}", argument="n")
    seed = check_seed(seed)
    lo, hi = slots if slots is not None else (0, n)
    if not 0 <= lo < hi <= n:
        raise SimulationError(f"slots {lo}:{hi} must satisfy 0 <= start < stop <= n = {n}")
    if batch_size < 1:
        raise SimulationError(f"batch_size must be at least 1, got {batch_size}")
    backend = resolve_backend(backend)
    scene = build_scene(cfg)
    rest = scene.rest_positions
    workers = workers or os.cpu_count() or 1
    report = report if report is not None else SimReport()

    m = hi - lo
    positions = np.zeros((m, spec.n_vertices, 3), np.float64)
    obstacle_type = np.zeros(m, np.int64)
    family = np.zeros(m, np.int64)
    obstacle_params = np.zeros((m, 6), np.float64)
    attempts = np.zeros(m, np.int64)
    pending = np.arange(m)
    chunks_used = np.zeros(m, np.int64)
    if backend == "mjx":
        from jaxtouch.sim.backend_mjx import MjxRunner

        runner = MjxRunner(scene, batch_size, log=log, mesh=mesh)
    while pending.size:
        interrupts.check()
        if int(attempts[pending].max()) >= cfg.max_attempts:
            raise SimulationError(
                f"{object_name}: a configuration failed {cfg.max_attempts} times in a row "
                f"({dict(report.reasons)}); the simulation parameters are unstable")
        capacity = runner.capacity(pending.size) if backend == "mjx" else pending.size
        run_slots, run_attempts = _plan_attempts(pending, attempts, capacity)
        params = sample_worlds(cfg, rest, seed, lo + run_slots, run_attempts)
        if backend == "c":
            from jaxtouch.sim.backend_c import simulate_c

            x, codes, chunks = simulate_c(scene, params, workers=workers, progress=progress)
        else:
            x, codes, chunks = runner.run(params, progress=progress)
        still = []
        for s in pending:
            tried = np.flatnonzero(run_slots == s)             # in increasing attempt order
            ok = tried[codes[tried] == status.OK]
            failed = tried[: np.searchsorted(tried, ok[0])] if ok.size else tried
            for code in codes[failed]:
                report.reasons[status.NAMES[int(code)]] += 1
            report.n_rejected += int(failed.size)
            attempts[s] += failed.size
            if ok.size:
                w = ok[0]
                positions[s] = x[w]
                obstacle_type[s] = params.obstacle_type[w]
                family[s] = params.family[w]
                obstacle_params[s] = np.concatenate([params.obstacle_pos[w], params.obstacle_size[w]])
                chunks_used[s] = chunks[w]
            else:
                still.append(s)
        pending = np.asarray(still, np.int64)
    report.mean_chunks = float(chunks_used.mean())

    from jaxtouch.sim.families import FAMILY_NAMES
    from jaxtouch.sim.severity import severity_batch, severity_name

    occluded, area = severity_batch(positions, rest, cfg)
    sim_params = cfg.to_dict()
    # (a runner that does not say where it ran gets the weaker, GPU, guarantee)
    device = getattr(runner, "device_name", "unknown") if backend == "mjx" else "cpu"
    sim_params.update(backend=backend, rejected_by_reason=dict(report.reasons),
                      mean_settle_time=report.mean_chunks * cfg.chunk_time, n_total=n, slots=[lo, hi],
                      test_fraction=test_fraction, severity=severity_name(cfg))
    return Dataset(
        object=object_name,
        positions=positions.astype(np.float32),
        rest_positions=rest.astype(np.float32),
        severity=np.asarray(occluded, np.float32),
        area_ratio=np.asarray(area, np.float32),
        split=split_labels(n, test_fraction, seed)[lo:hi],
        obstacle_type=obstacle_type,
        obstacle_names=OBSTACLE_NAMES,
        obstacle_params=obstacle_params.astype(np.float32),
        seed=int(seed),
        backend=backend,
        n_rejected=report.n_rejected,
        sim_params=sim_params,
        determinism=determinism(backend, device),
        provenance=provenance(backend, device),
        family=np.asarray([FAMILY_NAMES[f] for f in family]),
    )
