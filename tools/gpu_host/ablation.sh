#!/usr/bin/env bash
# GPU stage: what symmetry augmentation and the scene families each buy, for the cloth
# (experiments/augmentation_ablation.py at the default training settings: four 5-member
# ensembles of 2,500 steps, each scored on both test splits and the held-out edge family under
# every grid symmetry). Needs
# the shipped assets (SLIM_DIRS="results/paper" slim_tree.sh on) and the drop-only cloth it
# replaced, carried as .aug/cloth_drop_only.npz:
#   mkdir -p .aug && git show a1ebd68:jaxtouch/assets/data/cloth.npz > .aug/cloth_drop_only.npz
#   BUDGET_S=560 bash tools/gpu_host/ablation.sh           # carry [".aug"]
# A later call on the same warm machine skips the cells already trained. Comes back:
# aug_cloth.json (the table's rows), aug.log.
source tools/gpu_host/env.sh
timeout "${BUDGET_S:-560}" python3 experiments/augmentation_ablation.py --object cloth \
    --old-data "${OLD:-.aug/cloth_drop_only.npz}" --work "$W/aug" --out "$OUT/aug_cloth.json" > "$OUT/aug.log" 2>&1
echo "rc=$?" >> "$OUT/aug.log"; tail -12 "$OUT/aug.log"
