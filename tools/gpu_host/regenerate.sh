#!/usr/bin/env bash
# GPU stage: every shipped dataset with the pinned MuJoCo 4.2 stack, in one call. The cloth runs on
# MJX-warp on the card (CLOTH_BATCH worlds a batch, default 256); the rope and the soft body on C
# MuJoCo threads of the host at the same time, so the card is left to the cloth, and
# the first 64 cloth slots on C too, so the two backends' settle rates compare on the same seeds.
# Then each object's held-out scene family (edge, 200 configurations, all test). Needs the .gpu3
# parts (tools/gpu_host/stage3.sh) carried as usual. Comes back, each file as soon as it exists:
#   cloth_mjx.tgz (the cloth's pieces) rope.npz softbody.npz cloth_edge.npz rope_edge.npz softbody_edge.npz
#   cloth_c64.npz logs.tgz. A later call on the same warm machine skips every file an earlier one made (CLOTH_FROM=A starts the cloth at slot A).
# C_OBJECTS (default "rope softbody") names the objects made on the host's C threads: C is
# bit-deterministic, so a set made elsewhere (C_OBJECTS="" here, the rope and soft body on a CPU
# machine with the same commands) is the same file; C64_WORKERS (default 4) sizes the cloth's C run.
source tools/gpu_host/env.sh
end=$((SECONDS + ${BUDGET_S:-560}))
L=$W/regen; mkdir -p "$L"
{ nvidia-smi --query-gpu=name,memory.total --format=csv
  python3 -c "import jax, mujoco, warp; print('jax', jax.__version__, 'mujoco', mujoco.__version__, 'warp', warp.__version__, jax.devices())"
  nproc; date -u; } > "$L/env.log" 2>&1
pack() { tar -czf "$OUT/logs.tgz" -C "$L" . 2>/dev/null; }
sim() {  # name, seconds, args...: run one simulate, copy its file to $OUT when it lands
  local name=$1 secs=$2; shift 2
  [[ -f $W/$name.npz ]] && { stamp "have $name" >> "$L/stages.txt"; return; }   # made by an earlier call here
  (( secs > 20 )) || { echo "skip $name: no time" >> "$L/$name.log"; return; }
  stamp "start $name" >> "$L/stages.txt"
  ( time timeout "$secs" python3 -m jaxtouch simulate "$@" --out "$W/$name.npz" ) > "$L/$name.log" 2>&1
  stamp "end $name rc=$?" >> "$L/stages.txt"
  [[ -f $W/$name.npz ]] && cp "$W/$name.npz" "$OUT/"
  pack
}
c_objects=" ${C_OBJECTS-rope softbody} "
if [[ $c_objects == *" rope "* ]]; then
( sim rope $((end - SECONDS - 30)) --object rope --n 1000 --seed 0 --backend c --workers 3
  sim rope_edge $((end - SECONDS - 20)) --object rope --n 200 --seed 1 --backend c --workers 3 --family edge ) &
fi
if [[ $c_objects == *" softbody "* ]]; then
( sim softbody $((end - SECONDS - 30)) --object softbody --n 1000 --seed 0 --backend c --workers 7
  sim softbody_edge $((end - SECONDS - 20)) --object softbody --n 200 --seed 1 --backend c --workers 7 --family edge ) &
fi
( sim cloth_c64 $((end - SECONDS - 60)) --object cloth --n 1000 --seed 0 --backend c --workers "${C64_WORKERS:-4}" --slots 0:64 ) &
# The cloth in pieces of CLOTH_PIECE slots (default 256), packed into cloth_mjx.tgz after each one, so a
# call that ends early keeps every finished piece; `jaxtouch merge-datasets` joins them into the one-run set.
piece=${CLOTH_PIECE:-256}
for ((a = ${CLOTH_FROM:-0}; a < 1000; a += piece)); do
  b=$((a + piece < 1000 ? a + piece : 1000))
  sim "cloth_$a" $((end - SECONDS - 60)) --object cloth --n 1000 --seed 0 --backend mjx \
    --batch-worlds "${CLOTH_BATCH:-256}" --slots "$a:$b"
  rm -f "$OUT/cloth_$a.npz"; [[ -f $W/cloth_$a.npz ]] || break
  (cd "$W" && tar -czf "$OUT/cloth_mjx.tgz" cloth_[0-9]*.npz)
done
# All pieces in: the one-run cloth set in $W/data/cloth.npz, where object_stage.sh trains on it.
if [[ -z $(for ((a = 0; a < 1000; a += piece)); do [[ -f $W/cloth_$a.npz ]] || echo missing; done) ]]; then
  mkdir -p "$W/data" && python3 -m jaxtouch merge-datasets --out "$W/data/cloth.npz" "$W"/cloth_[0-9]*.npz >> "$L/merge.log" 2>&1
fi
sim cloth_edge $((end - SECONDS - 15)) --object cloth --n 200 --seed 1 --backend mjx --batch-worlds "${CLOTH_BATCH:-256}" --family edge
wait
pack
ls -la "$OUT"
