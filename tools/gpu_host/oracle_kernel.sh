#!/usr/bin/env bash
# GPU stage: the expected oracle step (cloth, 5 members, K = 15, 400 candidates x 4 draws) by XLA,
# by the split model with its tail in XLA, and by the fused tail kernel at several tilings
# (ROWSxWARPSxCHUNK[xSTAGES]), against the card's floor.
# Each group is its own benchmark run under a time limit (a tiling whose Triton compile hangs
# costs only its group), written to $OUT/oracle_kernel.tgz after each one. Needs nothing carried
# (no MuJoCo). Override the groups with TILINGS="128x8x64 64x4x64,128x4x32x2" (space-separated
# runs of comma-separated tilings), the tails with TAILS=pallas,pallas_rows (default pallas);
# ONLY_FUSED=1 skips the split-model and XLA-flag runs.
MJX_OPTIONAL=1 source tools/gpu_host/env.sh
end=$((SECONDS + ${BUDGET_S:-540}))
L=$W/oracle_kernel; mkdir -p "$L"
nvidia-smi --query-gpu=name,memory.total --format=csv > "$L/env.log" 2>&1
run() {  # run NAME ARGS...: bench_oracle.py with what is left of the budget (at most 170 s)
  local name=$1; shift
  local left=$((end - SECONDS - 10)); (( left > 40 )) || { echo "skip $name: no time" >> "$L/stages.txt"; return; }
  stamp "start $name" >> "$L/stages.txt"
  timeout $((left < 170 ? left : 170)) python3 benchmarks/bench_oracle.py --object cloth --members 5 --budget 15 \
    --loop-repeats 0 --repeats 10 "$@" --json "$L/$name.json" > "$L/$name.log" 2>&1
  stamp "end $name rc=$?" >> "$L/stages.txt"
  tgz oracle_kernel -C "$L" .
}
[[ -n ${ONLY_FUSED:-} ]] || run split --fused off --split
i=0
for group in ${TILINGS:-128x8x64,128x4x64,128x8x32 128x8x128,64x4x64,128x4x32,64x8x64 256x8x64,256x8x32}; do
  run "fused_$i" --fused on --fused-tails "${TAILS:-pallas}" --fused-tilings "$group"; i=$((i + 1))
done
[[ -n ${ONLY_FUSED:-} ]] || XLA_FLAGS="${XLA_FLAGS:-} --xla_gpu_triton_gemm_any=true" run xla_triton_gemm_any --fused off
ls -la "$OUT"
