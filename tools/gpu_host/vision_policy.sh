#!/usr/bin/env bash
# GPU stage: the vision experiment's learned policy at the default schedule (4 rounds against its own
# expected oracle) on the shipped cloth models, in calls of at most 10 minutes. One round takes about
# 170 s on an H100, so the schedule outlasts one call: the whole training state is kept in
# $W/vision_policy_state after every round, and the same command again on the warm machine resumes
# after the last round it finished (a fresh machine starts over). Needs nothing carried but the tree.
# Comes back: vision_acquisition.tgz (checkpoints/cloth/vision_acquisition once all rounds are done,
# else vision_acquisition_partial with `rounds_completed` in its config.json) and stage.log.
#   BUDGET_S=560 bash tools/gpu_host/vision_policy.sh      # then again, while the machine is warm
# (a CPU smoke test: W=/tmp/jtv OUT=/tmp/outv VISION_PRESET=tiny VISION_POLICY_PRESET=tiny bash tools/gpu_host/vision_policy.sh)
source tools/gpu_host/env.sh
log=$OUT/stage.log; V=$W/vision_policy; mkdir -p "$V"
{ nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null
  python3 -c "import jax; print('jax', jax.__version__, jax.devices())"; stamp "start vision policy"; } > "$log" 2>&1
# 16 candidates x 8 rollouts at once: 200 asked for 114 GiB on an H200, 50 for more than an H100 has.
timeout $(( ${BUDGET_S:-560} - 20 )) python3 experiments/vision.py --preset "${VISION_PRESET:-protocol}" --out "$V/run" \
    --train-policy "$V/vision_acquisition" --policy-preset "${VISION_POLICY_PRESET:-default}" \
    --oracle-batch-size "${VISION_ORACLE_BATCH:-16}" --rollout-batch-size 8 \
    --snapshot "$V/vision_acquisition_partial" --state "$W/vision_policy_state" >> "$log" 2>&1
rc=$?; stamp "vision policy rc=$rc" >> "$log"
if [[ -d $V/vision_acquisition ]]; then tgz vision_acquisition -C "$V" vision_acquisition
elif [[ -d $V/vision_acquisition_partial ]]; then tgz vision_acquisition -C "$V" vision_acquisition_partial; fi
ls -la "$OUT" >> "$log"
exit $rc
