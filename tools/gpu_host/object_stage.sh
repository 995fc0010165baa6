#!/usr/bin/env bash
# GPU stage, one or more objects in one call (needs no MuJoCo: no staging): for each object of
# OBJECTS, both estimator ensembles at the default settings (M = 5, 2,500 steps, batch 32,
# seed 0), all side by side on the card; then each object's own learned acquisition on its own
# oracle with its new cross-attention ensemble (default schedule unless ACQ_ARGS says otherwise,
# snapshotted after every round, so a cut-off run still brings back the completed rounds); then
# the GPU benchmark rows (BENCHES, default none) with what is left of BUDGET_S (default 480).
#   OBJECTS="cloth softbody" BENCHES="oracle ensemble latency" bash tools/gpu_host/object_stage.sh
# (TRAIN_ARGS / ACQ_ARGS, or ACQ_ARGS_<object> for one object, are appended to the commands: a CPU smoke test of this script is
#  OBJECTS=rope TRAIN_ARGS="--steps 20 --batch-size 4 --width 16" ACQ_ARGS="--preset tiny" ...)
# Comes back (<= 8 files): stage.log, logs.tgz (every training log), ckpt_<o>.tgz per object
# (<o>/xattn, <o>/deepsets, <o>/acquisition or <o>/acquisition_partial, repacked as each lands),
# bench.tgz. ESTIMATORS=shipped skips training (the policy uses jaxtouch/assets/checkpoints/<o>/xattn);
# BENCHES_FIRST="oracle ensemble latency" runs those rows first, within BENCH_BUDGET_S (180).
source tools/gpu_host/env.sh
objects=${OBJECTS:-${OBJECT:?OBJECTS="rope cloth softbody"}}
end=$((SECONDS + ${BUDGET_S:-480}))
log=$OUT/stage.log
mkdir -p "$W/ckpt" "$W/logs"
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$log" 2>&1
pack() {  # pack OBJECT: everything of the object written so far -> $OUT/ckpt_<o>.tgz (and the logs)
  local o=$1
  local list=$W/pack_$o.$BASHPID.list
  ( cd "$W/ckpt" && ls -d "$o"/* 2>/dev/null ) > "$list"
  [[ -s $list ]] && tgz "ckpt_$o" -C "$W/ckpt" -T "$list"; rm -f "$list"
  tgz logs -C "$W" logs
}
data_of() {  # the object's dataset: made on this machine ($W/data, e.g. by regenerate.sh) or the shipped one
  if [[ -f $W/data/$1.npz ]]; then echo "$W/data/$1.npz"; else echo "jaxtouch/assets/data/$1.npz"; fi
}
train() {  # train OBJECT ARCH: one ensemble, packed as soon as it is written
  local o=$1 a=$2
  stamp "train $o $a on $(data_of "$o")" >> "$log"
  ( time timeout $((end - SECONDS - 20)) python3 -m jaxtouch train --object "$o" --arch "$a" --members 5 --steps 2500 \
      --seed 0 --data "$(data_of "$o")" --out "$W/ckpt/$o/$a" --no-progress ${TRAIN_ARGS:-} ) > "$W/logs/train_${o}_$a.log" 2>&1
  stamp "train $o $a rc=$?" >> "$log"
  pack "$o"
  touch "$W/done_${o}_$a"
}
policy() {  # policy OBJECT: the object's own acquisition, on its new cross-attention ensemble
  local o=$1 extra=ACQ_ARGS_$1
  until [[ -f $W/done_${o}_xattn ]]; do sleep 2; done
  [[ -d $W/ckpt/$o/xattn ]] && (( end - SECONDS > 60 )) || { stamp "train-policy $o skipped" >> "$log"; return; }
  stamp "train-policy $o" >> "$log"
  ( time timeout $((end - SECONDS - 15)) python3 -m jaxtouch train-policy --object "$o" --estimator "$W/ckpt/$o/xattn" \
      --data "$(data_of "$o")" --out "$W/ckpt/$o/acquisition" --snapshot "$W/ckpt/$o/acquisition_partial" --seed 0 \
      ${!extra:-${ACQ_ARGS:-}} ) > "$W/logs/acq_$o.log" 2>&1
  stamp "train-policy $o rc=$?" >> "$log"
  [[ -d $W/ckpt/$o/acquisition ]] && rm -rf "$W/ckpt/$o/acquisition_partial"
  pack "$o"
}
if [[ -n ${BENCHES_FIRST:-} ]]; then  # benchmark rows first, on an otherwise idle card
  BENCHES=$BENCHES_FIRST BUDGET_S=${BENCH_BUDGET_S:-180} bash tools/gpu_host/bench.sh
fi
pids=()
rm -f "$W"/done_*
for o in $objects; do
  if [[ ${ESTIMATORS:-train} == shipped ]]; then  # no training: the policy uses the shipped ensemble
    mkdir -p "$W/ckpt/$o" && cp -r "jaxtouch/assets/checkpoints/$o/xattn" "$W/ckpt/$o/xattn" && touch "$W/done_${o}_xattn"
    stamp "using the shipped checkpoints/$o/xattn" >> "$log"; continue
  fi
  train "$o" deepsets & pids+=($!)
  train "$o" xattn & pids+=($!)
done
for o in ${ACQ_OBJECTS:-$objects}; do policy "$o" & pids+=($!); done
wait "${pids[@]}"
if [[ -n ${BENCHES:-} ]] && (( end - SECONDS > 60 )); then
  BENCHES=$BENCHES BUDGET_S=$((end - SECONDS - 5)) bash tools/gpu_host/bench.sh
fi
stamp "done" >> "$log"; ls -la "$OUT" >> "$log"
