#!/usr/bin/env bash
# Here (dev machine): pack a run (default results/paper) into .paper/paper_run.tgz.* (15 MB parts)
# for a GPU call that carries [".paper", ".whl"]. A call copies at most 64 MiB with the tree, and
# the whole committed paper run no longer fits beside it: OBJECTS="cloth" keeps only those
# objects' models and chunk caches (what the cloth and vision oracles need). Figures are left out
# (the report step draws them again).
#   OBJECTS="cloth" bash tools/gpu_host/pack_run.sh        # then slim_tree.sh on, then the call
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
run=${1:-results/paper}
[[ -d $run ]] || { echo "pack_run.sh: no run at $run" >&2; exit 2; }
excl=(--exclude=./figures)
if [[ -n ${OBJECTS:-} ]]; then
  for o in cloth rope softbody; do
    [[ " $OBJECTS " == *" $o "* ]] && continue
    excl+=(--exclude="./checkpoints/$o" --exclude="./.partial/*_$o-*")
  done
fi
rm -rf .paper && mkdir -p .paper
tar -czf - -C "$run" "${excl[@]}" . | split -b 15000000 - .paper/paper_run.tgz.
du -sh .paper
