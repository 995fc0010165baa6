#!/usr/bin/env bash
# GPU stage: the GPU rows of benchmarks/bench_sim.py (MJX-warp on the card vs C MuJoCo on one core
# of the same host), one process per object so a cut-off call keeps the finished ones, then the
# settled-configurations/s run where time is left. Everything lands in $OUT/sim_bench.tgz after
# each step, within BUDGET_S seconds (default 540); Warp's kernel cache goes to $OUT/warpcache.tgz
# (carry it back as .wcache/warpcache.tgz and a fresh machine skips the compile).
# STAGES=settle runs benchmarks/bench_settle.py instead: settled configurations/s of MJX-warp on the
# card vs C MuJoCo on one core and on all cores, cloth, rope and soft body, in one process
# ($B/settle.json, rewritten after every row; SETTLE_ARGS are appended, e.g. SETTLE_ARGS="--objects
# cloth --mjx-worlds cloth=1024 --set mjx_iterations=100" for the cloth at MuJoCo's converged solver).
# Needs the pinned MuJoCo 4.2 stack: the .gpu3 calls of tools/gpu_host/stage3.sh (p1, p2, then p3
# with this script).
source tools/gpu_host/env.sh
end=$((SECONDS + ${BUDGET_S:-540}))
B="$W/sim_bench"; mkdir -p "$B"
{ nvidia-smi --query-gpu=name,memory.total --format=csv
  python3 -c "import jax, mujoco, warp; print('jax', jax.__version__, 'mujoco', mujoco.__version__, 'warp', warp.__version__, jax.devices())"
  nproc; } > "$B/env.log" 2>&1
pack() {
  tar -czf "$OUT/sim_bench.tgz" -C "$W" sim_bench
  if [[ -d $WARP_CACHE_PATH ]]; then
    tar -czf /tmp/warpcache.tgz -C /tmp warpcache
    (( $(stat -c %s /tmp/warpcache.tgz) < 16000000 )) && cp /tmp/warpcache.tgz "$OUT/"
  fi
}
one() {  # one NAME ARGS...: bench_sim with what is left of the budget
  local name=$1; shift
  (( end - SECONDS > 60 )) || { echo "skip $name: no time" >> "$B/stages.txt"; return; }
  stamp "start $name" >> "$B/stages.txt"
  timeout $((end - SECONDS - 15)) python3 benchmarks/bench_sim.py "$@" --out "$B/$name.json" > "$B/$name.log" 2>&1
  stamp "$name rc=$?" >> "$B/stages.txt"
  pack
}
W1=${SIM_WORLDS:-1024}
# The world-steps stages time both MJX-warp solvers side by side (MJX_SOLVERS, default newton,cg).
# STAGES picks and orders the stages, e.g. STAGES="cloth_settle rope_settle softbody_settle"
# once the world-steps rows are in (carry .wcache/warpcache.tgz so the Warp compile is skipped).
for stage in ${STAGES:-cloth rope softbody cloth_settle}; do
  case $stage in
    cloth|rope|softbody) one "$stage" --objects "$stage" --worlds "$W1" --c-worlds 4 --no-settle \
                           --mjx-solvers "${MJX_SOLVERS:-newton,cg}" ;;
    settle) (( end - SECONDS > 60 )) || { echo "skip settle: no time" >> "$B/stages.txt"; continue; }
            stamp "start settle" >> "$B/stages.txt"
            timeout $((end - SECONDS - 10)) python3 benchmarks/bench_settle.py --out "$B/settle.json" \
              --budget-s $((end - SECONDS - 25)) ${SETTLE_ARGS:-} > "$B/settle.log" 2>&1
            stamp "settle rc=$?" >> "$B/stages.txt"; pack ;;
    *_settle) one "$stage" --objects "${stage%_settle}" --worlds "${SETTLE_WORLDS:-256}" --c-worlds 2 --c-settle-worlds 2 ;;
    *) echo "unknown stage $stage" >&2; exit 2 ;;
  esac
done
ls -la "$OUT"; cat "$B/stages.txt"; grep -h "world-steps" "$B"/*.log; [[ -f $B/settle.log ]] && tail -8 "$B/settle.log"
