#!/usr/bin/env bash
# Here (dev machine): keep the shipped checkpoints (31 MB) out of the copy of the working tree
# that a device call takes, so that a staged part (.gpu3/p*, 33 MB) or the paper run's parts
# (.paper) fit the call's 64 MiB. `on` drops checkpoints/ from the index (the files stay on
# disk) and ignores it locally; `off` restores both. No GPU stage that trains from scratch or
# benchmarks the simulator reads checkpoints/. Never commit while it is on.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"
case ${1:-} in
  on)  git rm -r -q --cached checkpoints
       grep -qx '/checkpoints/' .git/info/exclude || echo /checkpoints/ >> .git/info/exclude ;;
  off) sed -i '\#^/checkpoints/$#d' .git/info/exclude
       git reset -q -- checkpoints ;;
  *)   echo "usage: $0 on|off" >&2; exit 2 ;;
esac
# The size a call would copy (files deleted but still in the index do not count, nor fail it).
git ls-files -z | xargs -0 du -cb 2>/dev/null | tail -1 || true
