#!/usr/bin/env bash
# GPU stage: every shipped cloth model, retrained in one call on the cloth set this machine just
# made (regenerate.sh's $W/data/cloth.npz; else the shipped one), at the default settings:
# the cross-attention and global-pool ensembles, the fitted baselines, the learned acquisition
# (on the expected oracle, with the new ensemble), the depth cache and the vision+touch ensemble
# (256 depth points per frame), then the vision experiment's own learned policy. They are laid
# out as an asset folder, $W/home/{data,checkpoints/cloth} (what JAXTOUCH_HOME points at), and
# packed into $OUT/cloth_models.tgz as each one lands. Needs no MuJoCo part when the depth cache
# comes with the data ($W/data/cloth_vision.npz, rendered on a CPU with `jaxtouch render-vision`);
# rendering it here needs the MuJoCo stack (the .gpu3 parts). Every job reads $H as
# JAXTOUCH_HOME, so the checkpoints record data/cloth.npz and checkpoints/cloth/xattn as the
# shipped models do. Then, where
# ACQ_OBJECTS names them (e.g. "softbody"), those objects' acquisitions on the shipped
# ensembles of the tree ($OUT/acq_<object>.tgz). Comes back: cloth_models.tgz (what this call made), acq_*.tgz, stage.log, logs.tgz.
#   BUDGET_S=560 bash tools/gpu_host/cloth_models.sh
# (a CPU smoke test: W=/tmp/jtc OUT=/tmp/outc TRAIN_ARGS="--steps 10 --batch-size 4 --width 16 --members 2"
#  ACQ_ARGS="--preset tiny" VISION_ARGS="--steps 10 --batch-size 4 --width 16 --members 2 --points 16"
#  VISION_PRESET=tiny VISION_POLICY_PRESET=tiny bash tools/gpu_host/cloth_models.sh)
source tools/gpu_host/env.sh
end=$((SECONDS + ${BUDGET_S:-560}))
H=$W/home; C=$H/checkpoints/cloth; mkdir -p "$H/data" "$C" "$W/logs"
log=$OUT/stage.log
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; } > "$log" 2>&1
src=$W/data/cloth.npz; [[ -f $src ]] || src=jaxtouch/assets/data/cloth.npz
[[ -f $H/data/cloth.npz ]] || cp "$src" "$H/data/cloth.npz"
[[ -f $W/data/cloth_vision.npz && ! -f $H/data/cloth_vision.npz ]] && cp "$W/data/cloth_vision.npz" "$H/data/"
stamp "cloth data: $src" >> "$log"
export JAXTOUCH_HOME=$H
# Only what this call made comes back (a carried-in home stays out: one file may hold 16 MiB at most).
made=$W/made.txt; touch "$made"
pack() { local list; list=$(sort -u "$made"); [[ -n $list ]] || { tgz logs -C "$W" logs; return; }
         tgz cloth_models --exclude='.*.training' -C "$H" $list && tgz logs -C "$W" logs; }
job() {  # job NAME OUTPUT COMMAND...: run unless OUTPUT exists, within the budget, then pack
  local name=$1 out=$2; shift 2
  [[ -e $out ]] && { stamp "$name: already there" >> "$log"; return 0; }
  (( end - SECONDS > 40 )) || { stamp "$name: no time" >> "$log"; return 1; }
  stamp "start $name" >> "$log"
  ( time timeout $((end - SECONDS - 15)) "$@" ) > "$W/logs/$name.log" 2>&1
  local rc=$?; stamp "$name rc=$rc" >> "$log"
  [[ -e $out ]] && ( flock 9; echo "${out#"$H"/}" >> "$made" ) 9> "$W/made.lock"
  pack; return $rc
}
D=$H/data/cloth.npz
( job train_xattn "$C/xattn" python3 -m jaxtouch train --object cloth --data "$D" --out "$C/xattn" --seed 0 --no-progress ${TRAIN_ARGS:-}
  job baselines "$C/baselines.json" python3 -m jaxtouch fit-baselines --object cloth --data "$D" --out "$C/baselines.json" ${BASE_ARGS:-}
  job acquisition "$C/acquisition" python3 -m jaxtouch train-policy --object cloth --data "$D" --estimator "$C/xattn" \
      --out "$C/acquisition" --snapshot "$W/acq_partial" --seed 0 --oracle-batch-size 100 --rollout-batch-size 8 ${ACQ_ARGS:-} ) &
a=$!
job train_deepsets "$C/deepsets" python3 -m jaxtouch train --object cloth --arch deepsets --data "$D" --out "$C/deepsets" \
    --seed 0 --no-progress ${TRAIN_ARGS:-} &
b=$!
( job render_vision "$H/data/cloth_vision.npz" python3 -m jaxtouch render-vision --object cloth --data "$D" \
      --out "$H/data/cloth_vision.npz" --workers "$(nproc)"
  job train_vision "$C/vision" python3 -m jaxtouch train-vision --object cloth --data "$D" --vision "$H/data/cloth_vision.npz" \
      --out "$C/vision" --seed 0 --no-progress ${VISION_ARGS:-} ) &
v=$!
wait $a $b $v
# The vision experiment's learned policy needs the new vision and touch-only models (through JAXTOUCH_HOME).
# 16 candidates x 8 rollouts at once: 200 asked for 114 GiB on an H200, 50 for more than an H100 has.
# Its 4 rounds (about 170 s each on an H100) outlast one call: the training state is kept in $W after
# every round, so the same command again on the warm machine resumes after the last round it finished.
job vision_policy "$C/vision_acquisition" python3 experiments/vision.py --preset "${VISION_PRESET:-protocol}" \
    --train-policy "$C/vision_acquisition" --policy-preset "${VISION_POLICY_PRESET:-default}" \
    --oracle-batch-size "${VISION_ORACLE_BATCH:-16}" --rollout-batch-size 8 --snapshot "$C/vision_acquisition_partial" \
    --state "$W/vision_policy_state"
[[ -d $C/vision_acquisition || ! -d $C/vision_acquisition_partial ]] || {
  echo checkpoints/cloth/vision_acquisition_partial >> "$made"; pack; }
for o in ${ACQ_OBJECTS:-}; do
  JAXTOUCH_HOME= job "acquisition_$o" "$W/acq/$o/acquisition" python3 -m jaxtouch train-policy --object "$o" --seed 0 \
      --out "$W/acq/$o/acquisition" --snapshot "$W/acq/$o/acquisition_partial" ${ACQ_ARGS:-}
  tgz "acq_$o" -C "$W/acq" "$o" 2>/dev/null
done
pack; stamp done >> "$log"; ls -la "$OUT" >> "$log"
