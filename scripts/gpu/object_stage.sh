#!/usr/bin/env bash
# GPU stage, one object in one call (needs no MuJoCo: no staging): both estimator ensembles at
# the default settings (M = 5, 2,500 steps, batch 32, seed 0) side by side on the card, then the
# object's own learned acquisition on its own oracle with the new cross-attention ensemble, then
# the GPU benchmark rows (BENCHES, default none) with what is left of BUDGET_S (default 480).
#   OBJECT=softbody BENCHES="oracle ensemble latency" bash scripts/gpu/object_stage.sh
# Comes back (<= 8 files): stage_<o>.log, train_<o>_<arch>.log, ckpt_<o>_<arch>.tgz,
# acq_<o>.log, acq_<o>.tgz, bench.tgz.
source scripts/gpu/env.sh
o=${OBJECT:?OBJECT=rope|cloth|softbody}
end=$((SECONDS + ${BUDGET_S:-480}))
d=${DATA:-data/$o.npz}
log=$OUT/stage_$o.log
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$log" 2>&1
train() {  # train ARCH: one ensemble, packed into $OUT as soon as it is written
  local a=$1
  stamp "train $o $a on $d" >> "$log"
  ( time timeout $((end - SECONDS - 20)) python3 -m jaxtouch train --object $o --arch $a --members 5 --steps 2500 \
      --seed 0 --data "$d" --out "$W/ckpt/$o/$a" --no-progress ) > "$OUT/train_${o}_$a.log" 2>&1
  stamp "train $o $a rc=$?" >> "$log"
  [[ -d $W/ckpt/$o/$a ]] && tar -czf "$OUT/ckpt_${o}_$a.tgz" -C "$W/ckpt" "$o/$a"
}
train deepsets &
dpid=$!
train xattn
if [[ -d $W/ckpt/$o/xattn ]] && (( end - SECONDS > 60 )); then
  stamp "train-policy $o" >> "$log"
  ( time timeout $((end - SECONDS - 15)) python3 -m jaxtouch train-policy --object $o --estimator "$W/ckpt/$o/xattn" \
      --data "$d" --out "$W/ckpt/$o/acquisition" --seed 0 ${ACQ_ARGS:-} ) > "$OUT/acq_$o.log" 2>&1
  stamp "train-policy $o rc=$?" >> "$log"
  [[ -d $W/ckpt/$o/acquisition ]] && tar -czf "$OUT/acq_$o.tgz" -C "$W/ckpt" "$o/acquisition"
fi
wait $dpid
if [[ -n ${BENCHES:-} ]] && (( end - SECONDS > 60 )); then
  BENCHES=$BENCHES BUDGET_S=$((end - SECONDS - 5)) bash scripts/gpu/bench.sh
fi
stamp "done" >> "$log"; ls -la "$OUT" >> "$log"
