#!/usr/bin/env bash
# The `paper` reproduction on a GPU host without a package index, in calls of at most 10 minutes:
#
#   bash tools/gpu_host/paper.sh                 # every part not finished yet
#   bash tools/gpu_host/paper.sh table1,report   # or only these parts / groups
#
# The run lives in $W/results while the machine stays warm. Every call ends by packing it:
# $OUT/paper_small.tgz (reports, results, figures, checkpoint configs and logs: what to commit)
# and the whole run split into $OUT/paper_run.tgz.aa, .ab, ... (15 MB each: a call brings back
# files of at most 16 MiB). Put those parts under ./.paper/ here and carry [".paper"]: a fresh
# machine continues from them; without .paper it continues from the committed results/paper/
# (the run in progress). The reproduction stops cleanly before LIMIT minutes (default 7;
# a part in progress then keeps its finished chunks); GUARD_S (default 540) kills a part that
# cannot stop by itself (a training run), so the packing always happens within the call.
# (A CPU smoke test: PRESET=tiny GUARD_S=60 W=/tmp/jtw OUT=/tmp/outp bash tools/gpu_host/paper.sh)
# RESUME=1 (a follow-up call on the machine the run is on, carrying a MuJoCo part in place of
# .paper) exits 7 at once, starting nothing, where the machine went cold: carry .paper then.
# STEPS="..." runs experiments/split_rollouts.py with those steps instead of reproduce (a run split
# across machines: e.g. the exact oracles here, the cheap policies on a CPU):
#   STEPS="active:cloth:oracle active:softbody:oracle sensitivity:cloth:oracle vision:oracle"
# (Any .gpu3 part carried too is staged by env.sh: see there.)
MJX_OPTIONAL=1 source tools/gpu_host/env.sh
R="$W/results"
# Checked before the committed run is copied in: a cold machine must not pass for the warm one
# (a guard after that copy would let a RESUME=1 call on a fresh machine go on from results/paper).
if [[ ${RESUME:-0} == 1 && ! -d "$R" ]] && ! compgen -G ".paper/paper_run.tgz.*" >/dev/null; then
  echo "RESUME=1 but no run on this machine ($R) and no .paper carried: carry [\".paper\", \".whl\"]" >&2
  exit 7
fi
# Room for the oracles' large buffers (JAX's default cap is 75 % of the card).
export XLA_PYTHON_CLIENT_MEM_FRACTION=${XLA_PYTHON_CLIENT_MEM_FRACTION:-.95}
if [[ ! -d "$R" ]] && compgen -G ".paper/paper_run.tgz.*" >/dev/null; then
  mkdir -p "$R" && cat .paper/paper_run.tgz.* | tar -xzf - -C "$R" || exit 3
elif [[ ! -d "$R" && -d results/paper/checkpoints ]]; then
  # The committed run in progress (results/paper/: its models, chunk caches and results).
  mkdir -p "$R" && cp -a results/paper/. "$R"/ || exit 3
fi
mkdir -p "$R"
only=()
[[ -n ${1:-} ]] && only=(--only "$1")
if [[ -n ${STEPS:-} ]]; then
  # A piece of a run split across machines (experiments/split_rollouts.py), e.g.
  # STEPS="train:acquisition-cloth active:cloth:oracle vision:oracle"
  stamp "split_rollouts --preset ${PRESET:-paper} $STEPS"
  # shellcheck disable=SC2086
  timeout "${GUARD_S:-540}" python3 experiments/split_rollouts.py --preset "${PRESET:-paper}" --out "$R" \
    --time-limit "${LIMIT:-7}" $STEPS > "$OUT/paper.log" 2>&1
else
  stamp "reproduce --preset ${PRESET:-paper} ${only[*]}"
  timeout "${GUARD_S:-540}" python3 -m jaxtouch reproduce --preset "${PRESET:-paper}" --out "$R" --time-limit "${LIMIT:-7}" "${only[@]}" \
    > "$OUT/paper.log" 2>&1
fi
rc=$?
stamp "rc=$rc"
( cd "$R" && find . -type f -size -2M ! -path "./.partial/*" ! -path "*/params/*" | tar -czf "$OUT/paper_small.tgz" -T - )
rm -f "$OUT"/paper_run.tgz.*
tar -czf - -C "$R" . | split -b 15000000 - "$OUT/paper_run.tgz."
ls -la "$OUT"
tr '\r' '\n' < "$OUT/paper.log" | grep -E '^\[' | tail -25
exit $rc
