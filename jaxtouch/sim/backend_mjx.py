"""MJX-warp backend: a batch of worlds in one compiled, vmapped `lax.scan` over control chunks.

The GPU fast path. It consumes exactly what the C backend consumes (`WorldParams` from
`families.sample_world`, the grab of `forces.py`) and applies the same per-chunk rules, so a
world's outcome code, settle chunk and settled positions mean the same on both backends:

- at the start of each crumple chunk the grab blends the vertex velocities (`grab_velocity`
  with `xp=jax.numpy`), then `chunk_steps` physics steps run;
- after the chunk: non-finite state or the BADQACC bit -> UNSTABLE; a buffer overflow bit -> OVERFLOW; a vertex
  out of bounds -> ESCAPED; after the crumple phase, max vertex speed under `settle_speed` for
  `settle_chunks` chunks in a row -> OK; still running at `max_chunks` -> UNSETTLED.

Per-world randomization: the obstacle's mocap position is Data (batched naturally); its size
(`geom_size`, with `geom_rbound` and `geom_aabb`, which the broadphase reads) goes through a
batched Model with an in_axes tree (the mujoco_playground domain-randomization pattern).

A finished world (settled or failed) keeps its recorded positions and code; its state is
pinned at the finishing configuration (a blown-up one at its initial state) with zero
velocity and warm start, so it cannot blow up or flood the shared contact buffer while the
rest of the batch runs. The host runs the compiled scan in segments of `segment_chunks` chunks,
so it can report progress and, in `run`, hand each slot whose world has finished the next world
(restarted in place, with its own chunk clock): worlds stream through the batch instead of
waiting for its slowest one. The segment function is compiled once per batch size.

Several devices (`mesh` with more than one device, `jaxtouch.core.sharding.make_mesh`): the world
batch is split over the devices with `sharding.shard_worlds` (`jax.shard_map`), each device
runs the same compiled segment on its own worlds with its own contact buffer, and no device
talks to another until the host reads the outcome codes. Batches are rounded up to a multiple
of the device count (the extra worlds are further attempts). One device runs the plain code.
Several hosts: give each host its own `--slots` piece and join them with `merge-datasets` (a
piece depends only on its slots), which needs no cross-host communication at all.

MJX-warp allocates contacts for all worlds in one buffer (`naconmax` is a total), so the
buffer is `batch * cfg.naconmax`; `njmax` is per world. MuJoCo Warp ORs overflow bits into a
per-world `overflow` mask (sticky until the Data is reset) and drops contacts silently, so every
set buffer bit rejects the world (OVERFLOW), and so does BADQACC (UNSTABLE: NaN, inf or a huge
qacc, C MuJoCo's mjWARN_BADQACC).

Only the first `Scene.vertex_dofs` (3N) entries of qpos/qvel are the flex vertices; the rope's
twist hinges (MuJoCo >= 4.0) follow them, start at zero and take no part in the grab or the
speed check.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxtouch.core import sharding
from jaxtouch.sim import status
from jaxtouch.sim.forces import grab_velocity
from jaxtouch.sim.scenes import Scene, obstacle_fields

RUNNING = -1
"""Outcome code of a world that has not finished yet (inside the scan only)."""


def _overflow_bits() -> tuple[int, int]:
    """(buffer bits, bad-acceleration bit) of MuJoCo Warp's per-world `overflow` mask.

    Buffer bits (NEFC, NJMAX_NNZ, BROADPHASE, NARROWPHASE, CCD, HFIELD, CONTACT_MATCH, NVMAX,
    EPA_HORIZON, TACTILE, and any bit a later MuJoCo Warp adds to ALL) mean dropped contacts or
    constraint rows: the world is rejected as OVERFLOW. BADQACC (MuJoCo 4.x) is a NaN, inf or huge
    qacc: the world is rejected as UNSTABLE. The solver's iteration-limit bits (ITERATIONS,
    LS_ITERATIONS) are no overflow of anything and are ignored, as C MuJoCo ignores an
    unconverged solver (the mask is sticky, so one slow solve would otherwise reject a world).
    """
    from mujoco.mjx.third_party.mujoco_warp import OverflowType as O

    bad = int(O.BADQACC)
    return int(O.ALL) & ~(int(O.ITERATIONS) | int(O.LS_ITERATIONS) | bad), bad


def bucket_size(n: int, batch_size: int) -> int:
    """Worlds per compiled batch for n pending worlds: the next power of two, at least
    batch_size // 16, at most batch_size.

    Few distinct sizes means few compilations: after a full first round, every later round of
    replacements (a few percent of the slots) runs at the floor size, compiled once. The
    padding is filled with further attempts of the pending slots by the caller, so it is
    useful work: a round of 64 worlds for 10 pending slots tries 6 or 7 attempts of each.
    """
    if n >= batch_size:
        return batch_size
    return min(batch_size, max(batch_size // 16, 1 << max(0, math.ceil(math.log2(max(n, 1))))))


@jax.tree_util.register_dataclass
@dataclasses.dataclass
class BatchState:
    """Carry of the chunk scan, batched over worlds on axis 0."""

    data: object
    """The MJX-warp Data of every world."""
    positions: jax.Array
    """(B, N, 3) vertex positions recorded when the world finished (else the latest)."""
    qpos_final: jax.Array
    """(B, nq) qpos the world is pinned at once finished."""
    code: jax.Array
    """(B,) outcome code, RUNNING until the world finishes."""
    chunks: jax.Array
    """(B,) control chunks simulated up to finishing."""
    quiet: jax.Array
    """(B,) consecutive slow chunks so far."""


def _obstacle_model_fields(scene: Scene, params):
    """Per-world obstacle geom fields of the whole model (geom_size, geom_rbound, geom_aabb)."""
    _, size, rbound, aabb = obstacle_fields(params.obstacle_type, params.obstacle_pos, params.obstacle_size, xp=jnp)
    return size, rbound, aabb.reshape(3, 2, 3)     # MJX-warp stores aabb as (centre, half size)


class MjxRunner:
    """Simulates batches of worlds with MJX (impl='warp'); `run` matches `backend_c.simulate_c`.

    Args:
      scene: the compiled scene.
      batch_size: the most worlds per compiled batch.
      segment_chunks: control chunks per compiled call between host progress checks.
      log: optional callable(str) for one line per batch and segment (e.g. print).
      mesh: devices to split every world batch over (`jaxtouch.core.sharding.make_mesh`); None
        or a one-device mesh runs the plain single-device program.
    """

    def __init__(self, scene: Scene, batch_size: int = 256, segment_chunks: int = 25, log=None,
                 mesh: jax.sharding.Mesh | None = None):
        import warp

        # No init banner or per-module load lines on stdout (the CLI's stdout is its summary);
        # `run_batch` logs one line before the first, compiling, call instead.
        warp.config.quiet = True
        warp.config.log_level = warp.LOG_WARNING
        import mujoco
        from mujoco import mjx

        if batch_size < 1:
            raise ValueError(f"batch_size must be at least 1, got {batch_size}")
        self.scene = scene
        self.cfg = scene.config
        self.batch_size = batch_size
        self.segment_chunks = segment_chunks
        self.log = log
        self._mjx = mjx
        self._mj_model = scene.model()
        solvers = {"newton": mujoco.mjtSolver.mjSOL_NEWTON, "cg": mujoco.mjtSolver.mjSOL_CG}
        if self.cfg.mjx_solver not in solvers:
            raise ValueError(f"unknown mjx_solver {self.cfg.mjx_solver!r}: expected one of {sorted(solvers)}")
        self._mj_model.opt.solver = solvers[self.cfg.mjx_solver]
        if self.cfg.mjx_iterations < 1:
            raise ValueError(f"mjx_iterations must be at least 1, got {self.cfg.mjx_iterations}")
        self._mj_model.opt.iterations = self.cfg.mjx_iterations
        mx = mjx.put_model(self._mj_model, impl="warp")
        # Overflows are read from the per-world mask and rejected; the kernels' printf for
        # every step of an overflowing world would only flood the log.
        self.model = mx.replace(opt=mx.opt.replace(_impl=dataclasses.replace(mx.opt._impl, warn_overflow=0)))
        self._templates: dict[int, object] = {}
        self._buffer_bits, self._badqacc_bit = _overflow_bits()
        geoms = np.asarray(scene.obstacle_geoms)
        self._geoms = geoms
        self.mesh = mesh if sharding.is_sharded(mesh) else None
        self.devices = 1 if self.mesh is None else self.mesh.size
        first = jax.devices()[0] if self.mesh is None else self.mesh.devices.flat[0]
        self.device_name = f"{first.platform}: {first.device_kind}" + (
            f" x{self.devices}" if self.devices > 1 else "")
        """Where the worlds run, e.g. 'gpu: NVIDIA H200' ('cpu: cpu' on a CPU); see `core.determinism`."""
        if self.mesh is None:
            self._init = jax.jit(self._init_batch)
            self._restart = jax.jit(self._restart_batch, donate_argnums=(1,))
            self._advance = jax.jit(self._advance_segment, static_argnames=("length",), donate_argnums=(1,))
        else:
            # Each device: the unpartitioned init / segment on its local worlds (Warp FFI calls
            # cannot be partitioned by XLA); the template and the chunk index are replicated.
            self._init = jax.jit(sharding.shard_worlds(self._init_batch, self.mesh, in_axes=(None, 0)))
            self._restart = jax.jit(sharding.shard_worlds(self._restart_batch, self.mesh, in_axes=(None, 0, 0, 0)),
                                    donate_argnums=(1,))
            self._advance = jax.jit(self._advance_sharded, static_argnames=("length",), donate_argnums=(1,))

    def capacity(self, n: int) -> int:
        """Worlds one call of `run` simulates for n pending worlds: n itself beyond one batch
        (the worlds stream through the batch's slots), else the bucketed size of one batch,
        whose extra slots take further attempts at no extra cost."""
        return n if n > self.batch_size else self._batch_worlds(n)

    def _batch_worlds(self, n: int) -> int:
        """The compiled size of a batch holding n (<= batch_size) worlds."""
        return sharding.padded_size(bucket_size(n, self.batch_size), self.devices)

    # ---- compiled pieces -------------------------------------------------------------

    def _batched_model(self, params):
        """The model with per-world obstacle geom fields, and its vmap in_axes tree."""
        size, rbound, aabb = jax.vmap(functools.partial(_obstacle_model_fields, self.scene))(params)
        g = self._geoms
        mx = self.model
        batched = mx.replace(
            geom_size=jnp.broadcast_to(mx.geom_size, size.shape[:1] + mx.geom_size.shape).at[:, g].set(size),
            geom_rbound=jnp.broadcast_to(mx.geom_rbound, rbound.shape[:1] + mx.geom_rbound.shape).at[:, g].set(rbound),
            geom_aabb=jnp.broadcast_to(mx.geom_aabb, aabb.shape[:1] + mx.geom_aabb.shape).at[:, g].set(aabb),
        )
        in_axes = jax.tree_util.tree_map(lambda _: None, mx)
        in_axes = in_axes.replace(geom_size=0, geom_rbound=0, geom_aabb=0)
        return batched, in_axes

    def _init_batch(self, template, params) -> BatchState:
        mjx = self._mjx
        model, in_axes = self._batched_model(params)

        def one(m, p):
            mocap, _, _, _ = obstacle_fields(p.obstacle_type, p.obstacle_pos, p.obstacle_size, xp=jnp)
            qpos = self.scene.full_qpos(p.qpos0.astype(jnp.float32), xp=jnp)      # twist hinges at 0
            d = template.replace(qpos=qpos, qvel=jnp.zeros_like(template.qvel), mocap_pos=mocap.astype(jnp.float32))
            return mjx.forward(m, d)

        data = jax.vmap(one, in_axes=(in_axes, 0))(model, params)
        b = params.qpos0.shape[0]
        return BatchState(
            data=data,
            positions=data._impl.flexvert_xpos,
            qpos_final=data.qpos,
            code=jnp.full((b,), RUNNING, jnp.int32),
            chunks=jnp.zeros((b,), jnp.int32),
            quiet=jnp.zeros((b,), jnp.int32),
        )

    def _chunk(self, model, state: BatchState, params, in_axes) -> BatchState:
        """One control chunk of every world: grab, chunk_steps physics steps, checks.

        Each world keeps its own clock (`state.chunks`, the chunks it has simulated), so a world
        started later in a slot (`run`'s refills) sees the same grab schedule as one started
        with the batch."""
        cfg, mjx = self.cfg, self._mjx
        k = self.scene.vertex_dofs
        chunk = state.chunks
        running = state.code == RUNNING
        d = state.data

        def prepare(p, c, qpos, qvel, warmstart, qpos_final, run):
            grabbed = qvel.at[:k].set(grab_velocity(p, c.astype(jnp.float32) * cfg.chunk_time, qvel[:k], xp=jnp))
            grabbed = jnp.where(c < cfg.crumple_chunks, grabbed, qvel)
            return jnp.where(run, qpos, qpos_final), jnp.where(run, grabbed, 0.0), jnp.where(run, warmstart, 0.0)

        qpos, qvel, warmstart = jax.vmap(prepare)(
            params, chunk, d.qpos, d.qvel, d.qacc_warmstart, state.qpos_final, running)
        d = d.replace(qpos=qpos, qvel=qvel, qacc_warmstart=warmstart)
        step = jax.vmap(mjx.step, in_axes=(in_axes, 0))
        d = jax.lax.fori_loop(0, cfg.chunk_steps, lambda _, dd: step(model, dd), d)

        x = d._impl.flexvert_xpos
        stable = (jnp.all(jnp.isfinite(d.qpos), axis=-1) & jnp.all(jnp.isfinite(d.qvel), axis=-1)
                  & jnp.all(jnp.isfinite(x), axis=(-2, -1)) & ((d._impl.overflow & self._badqacc_bit) == 0))
        overflow = (d._impl.overflow & self._buffer_bits) != 0
        bound = cfg.scene_bound
        escaped = (jnp.any(jnp.abs(x[..., :2]) > bound, axis=(-2, -1)) | jnp.any(x[..., 2] < -0.05, axis=-1)
                   | jnp.any(x[..., 2] > bound, axis=-1))
        speed = jnp.sqrt(jnp.max(jnp.sum(d.qvel[:, :k].reshape(d.qvel.shape[0], -1, 3) ** 2, axis=-1), axis=-1))
        counting = chunk + 1 >= cfg.crumple_chunks
        quiet = jnp.where(counting, jnp.where(speed < cfg.settle_speed, state.quiet + 1, 0), state.quiet)
        settled = counting & (quiet >= cfg.settle_chunks)
        # The same order of checks as backend_c.run_world: the first failing check names the outcome.
        code = jnp.select(
            [~stable, overflow, escaped, settled, chunk + 1 >= cfg.max_chunks],
            [status.UNSTABLE, status.OVERFLOW, status.ESCAPED, status.OK, status.UNSETTLED],
            RUNNING,
        ).astype(jnp.int32)
        code = jnp.where(running, code, state.code)
        finishing = running & (code != RUNNING)
        return BatchState(
            data=d,
            positions=jnp.where(running[:, None, None], x, state.positions),
            # A blown-up world is pinned at its (finite) initial state instead.
            qpos_final=jnp.where(finishing[:, None],
                                 jnp.where(stable[:, None], d.qpos, self.scene.full_qpos(params.qpos0, xp=jnp)),
                                 state.qpos_final),
            code=code,
            chunks=jnp.where(running, chunk + 1, state.chunks),
            quiet=jnp.where(running, quiet, state.quiet),
        )

    def _restart_batch(self, template, state: BatchState, params, restart) -> BatchState:
        """Worlds where `restart` (B,) is set start again from their (new) params' initial
        state, exactly as `_init_batch` starts them (clock, counters, velocities, warm start,
        overflow mask and any carried state, e.g. the flex's plastic strain): every per-world
        field of the Data is taken from a fresh init. The fields all worlds share (the contact
        buffer, rebuilt at every step) stay as they are."""
        fresh = self._init_batch(template, params)
        b = restart.shape[0]

        def select(new, old):
            return jnp.where(restart.reshape((b,) + (1,) * (new.ndim - 1)), new, old)

        def pick(new, old, single):       # a per-world field has the single world's shape after B
            per_world = new.ndim >= 1 and new.shape[0] == b and new.shape[1:] == jnp.shape(single)
            return select(new, old) if per_world else old

        data = jax.tree_util.tree_map(pick, fresh.data, state.data, template)
        rest = jax.tree_util.tree_map(select, dataclasses.replace(fresh, data=None), dataclasses.replace(state, data=None))
        return dataclasses.replace(rest, data=data)

    def _advance_segment(self, params, state: BatchState, length: int) -> BatchState:
        model, in_axes = self._batched_model(params)

        def body(s, _):
            return self._chunk(model, s, params, in_axes), None

        state, _ = jax.lax.scan(body, state, None, length=length)
        return state

    def _advance_sharded(self, params, state: BatchState, length: int) -> BatchState:
        segment = functools.partial(self._advance_segment, length=length)
        return sharding.shard_worlds(segment, self.mesh, in_axes=(0, 0))(params, state)

    # ---- host loop -------------------------------------------------------------------

    def _template(self, batch: int):
        """A single-world Data whose contact buffer holds one device's share of `batch` worlds."""
        if batch not in self._templates:
            local = batch // self.devices
            template = self._mjx.make_data(
                self._mj_model, impl="warp", naconmax=local * self.cfg.naconmax, njmax=self.cfg.njmax)
            self._templates[batch] = template if self.mesh is None else sharding.replicate(template, self.mesh)
        return self._templates[batch]

    def run_batch(self, params, progress=None, label: str = ""):
        """Simulate exactly one batch (the leading size of params) to the end.

        Returns:
          (positions (B, N, 3) float64, status codes (B,), chunks simulated (B,)).
        """
        cfg = self.cfg
        b = int(params.qpos0.shape[0])
        if b % self.devices:
            raise ValueError(f"a batch of {b} worlds does not split over {self.devices} devices")
        params = self._device_params(params)
        self._log_compile(b, label)
        state = self._init(self._template(b), params)
        done_before = 0
        chunk0 = 0
        start = time.perf_counter()
        while chunk0 < cfg.max_chunks:
            length = min(self.segment_chunks, cfg.max_chunks - chunk0)
            state = self._advance(params, state, length=length)
            chunk0 += length
            codes = np.asarray(state.code)
            done = int(np.sum(codes != RUNNING))
            if progress is not None and done > done_before:
                progress(done - done_before)
            done_before = done
            if self.log is not None:
                ok = int(np.sum(codes == status.OK))
                self.log(f"{label}t={chunk0 * cfg.chunk_time:.2f}s: {done}/{b} finished ({ok} settled), "
                         f"{time.perf_counter() - start:.0f}s wall")
            if done == b:         # at the latest after max_chunks: the scan times worlds out
                break
        return (np.asarray(state.positions, np.float64), np.asarray(state.code).astype(np.int64),
                np.asarray(state.chunks).astype(np.int64))

    def _shard(self, a):
        return a if self.mesh is None else sharding.shard_batch(a, self.mesh)

    @staticmethod
    def _f32_params(params):
        """params as device arrays, the float fields in float32 (what the scan reads)."""
        params = jax.tree_util.tree_map(jnp.asarray, params)
        return params.replace(**{k: getattr(params, k).astype(jnp.float32) for k in (
            "qpos0", "obstacle_pos", "obstacle_size", "weights", "t0", "duration", "displacement", "lift", "press")})

    def _device_params(self, params):
        return self._shard(self._f32_params(params))

    def _slots(self, params):
        """`run`'s start: (every world's params on the device, the world each of the batch's
        slots starts with (-1: a padding slot), the world whose params each slot holds)."""
        n = int(params.qpos0.shape[0])
        b = self._batch_worlds(min(n, self.batch_size))
        slot = np.full(b, -1, np.int64)
        slot[: min(n, b)] = np.arange(min(n, b))
        return self._f32_params(params), slot, np.maximum(slot, 0)      # padding: copies of world 0

    def _gather(self, every, source):
        """The slots' params: rows `source` of every world's device params, split over the devices."""
        return self._shard(jax.tree_util.tree_map(lambda a: a[source], every))

    def _log_compile(self, b: int, label: str = ""):
        if self.log is not None and b not in self._templates:
            where = "" if self.mesh is None else f" over {self.devices} devices"
            self.log(f"{label}compiling for {b} worlds{where} (Warp kernels on first use: ~1 min on a CPU, "
                     f"~4 min on a cold GPU, then cached in ~/.cache/warp)")

    def warm_up(self, params) -> None:
        """Compile the start and restart programs `run` uses for these params' batch size
        (`run_batch` compiles the segment), without simulating: what a benchmark calls before
        timing `run`."""
        every, slot, source = self._slots(params)
        b = slot.size
        slot_params = self._gather(every, source)
        state = self._init(self._template(b), slot_params)
        state = self._restart(self._template(b), state, slot_params, self._shard(jnp.zeros((b,), bool)))
        jax.block_until_ready(state.code)

    def run(self, params, progress=None):
        """Simulate any number of worlds, streamed through one compiled batch of slots.

        The batch holds min(n, batch_size) worlds (bucketed; extra slots run copies of the
        first world, whose results are dropped). After every segment of `segment_chunks`
        chunks, each slot whose world has finished takes the next world and starts it from
        its initial state (`_restart`), so a slot never idles behind the batch's slowest world
        while worlds are left; each world keeps its own clock, so its outcome is the one it
        gets in a batch of its own (`run_batch`) up to float noise.

        Args:
          params: batched WorldParams (leading axis = world).
          progress: optional callable(k) told each time k worlds finish.

        Returns:
          (positions (n, N, 3) float64, status codes (n,), chunks simulated (n,)).
        """
        n = int(params.qpos0.shape[0])
        positions = np.zeros((n,) + tuple(self.scene.rest_positions.shape), np.float64)
        codes = np.full(n, status.UNSETTLED, np.int64)
        chunks = np.zeros(n, np.int64)
        if n == 0:
            return positions, codes, chunks
        every, slot, source = self._slots(params)    # slot: the world each slot simulates, -1: none
        b = slot.size
        started = min(n, b)
        self._log_compile(b)
        slot_params = self._gather(every, source)
        state = self._init(self._template(b), slot_params)
        finished = 0
        start = time.perf_counter()
        while (slot >= 0).any():
            state = self._advance(slot_params, state, length=self.segment_chunks)
            code = np.asarray(state.code)
            done = (slot >= 0) & (code != RUNNING)
            if done.any():
                worlds = slot[done]
                positions[worlds] = np.asarray(state.positions, np.float64)[done]
                codes[worlds] = code[done]
                chunks[worlds] = np.asarray(state.chunks)[done]
                finished += worlds.size
                if progress is not None:
                    progress(int(worlds.size))
                free = np.flatnonzero(done)
                slot[free] = -1
                take = free[: n - started]
                if take.size:
                    slot[take] = source[take] = np.arange(started, started + take.size)
                    started += take.size
                    restart = np.zeros(b, bool)
                    restart[take] = True
                    slot_params = self._gather(every, source)
                    state = self._restart(self._template(b), state, slot_params, self._shard(jnp.asarray(restart)))
            if self.log is not None:
                self.log(f"{finished}/{n} finished ({int(np.sum(codes[:started] == status.OK))} settled so far), "
                         f"{int(np.sum(slot >= 0))} of {b} slots running, {time.perf_counter() - start:.0f}s wall")
        return positions, codes, chunks
