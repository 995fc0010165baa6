#!/usr/bin/env bash
# GPU stage: the expected oracle step (cloth, 5 members, K = 15, 400 candidates x 4 draws) with
# the estimator tail's row-wise layers on Hopper's tensor cores (`impl='hopper'`), timed beside
# the XLA step and the two-kernel Triton tail in one run, against the card's floor; then the
# device time per kernel of the XLA and Hopper steps; then the row-wise layers alone (3.2 M rows)
# by XLA, Triton and the Hopper kernel. Needs nothing carried (no MuJoCo); each part
# is packed into $OUT/oracle_hopper.tgz as soon as it ends.
MJX_OPTIONAL=1 source tools/gpu_host/env.sh
L=$W/oracle_hopper; mkdir -p "$L"
nvidia-smi --query-gpu=name,memory.total --format=csv > "$L/env.log" 2>&1
stamp "start bench" >> "$L/stages.txt"
timeout 270 python3 benchmarks/bench_oracle.py --object cloth --members 5 --budget 15 --loop-repeats 0 \
  --repeats 10 --fused on --fused-tails hopper,pallas_rows --fused-tilings "${TILINGS:-128x8x64}" --attention-tiles "${ATTENTION:-16,32,64}" \
  --json "$L/bench.json" > "$L/bench.log" 2>&1
stamp "end bench rc=$?" >> "$L/stages.txt"
tgz oracle_hopper -C "$L" .
timeout 150 python3 benchmarks/profile_oracle.py --steps "${STEPS:-xla,hopper}" --top 8 > "$L/profile.log" 2>&1
stamp "end profile rc=$?" >> "$L/stages.txt"
tgz oracle_hopper -C "$L" .
timeout 120 python3 benchmarks/bench_tail_layers.py > "$L/layers.log" 2>&1
stamp "end layers rc=$?" >> "$L/stages.txt"
tgz oracle_hopper -C "$L" .
tail -n 25 "$L/bench.log" "$L/profile.log" "$L/layers.log"
