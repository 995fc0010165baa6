#!/usr/bin/env bash
# Here (dev machine): keep large tracked folders out of the copy of the working tree that a GPU
# call takes (64 MiB at most), so that a staged MuJoCo part or a run's packed parts fit beside it.
# `on` drops the folders from the index (the files stay on disk) and ignores them locally; `off`
# restores both. Never commit while it is on.
#   SLIM_DIRS="results/paper" bash tools/gpu_host/slim_tree.sh on     # keep the shipped assets (a bench)
#   bash tools/gpu_host/slim_tree.sh on                                # default: results/paper and the assets
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
read -r -a dirs <<< "${SLIM_DIRS:-results/paper jaxtouch/assets}"
all=(results/paper jaxtouch/assets)
case ${1:-} in
  on)  for d in "${dirs[@]}"; do
         git rm -r -q --cached "$d"
         grep -qx "/$d/" .git/info/exclude || echo "/$d/" >> .git/info/exclude
       done ;;
  off) # Every folder `on` may have dropped (any SLIM_DIRS given then), i.e. these and their subfolders.
       for d in "${all[@]}"; do
         sed -i "\\#^/$d\\(/.*\\)\\?/\$#d" .git/info/exclude 2>/dev/null || true
         git reset -q -- "$d"
       done ;;
  *)   echo "usage: [SLIM_DIRS='dir ...'] $0 on|off" >&2; exit 2 ;;
esac
# The size a call would copy (files deleted but still in the index do not count, nor fail it).
git ls-files -z | xargs -0 stat -c %s 2>/dev/null | awk '{s += $1} END {printf "%.1f MiB tracked\n", s / 1048576}' || true
