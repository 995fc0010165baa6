#!/usr/bin/env bash
# GPU stage: the estimator ensembles at the default settings (M = 5, 2,500 steps, batch 32,
# seed 0) for cloth and soft body, method first, ablation second. Each finished checkpoint is
# packed at once into $OUT/ckpt_<object>.tgz (every finished checkpoint of that object); an unfinished one resumes on the next call
# (its state dir stays in $W while the machine is warm). Data: $W/data/<object>.npz if an
# earlier stage made it on this machine, else the shipped jaxtouch/assets/data/<object>.npz.
source tools/gpu_host/env.sh
end=$((SECONDS + ${BUDGET_S:-520}))
for job in ${JOBS:-cloth:xattn softbody:xattn cloth:deepsets softbody:deepsets}; do
  o=${job%%:*}; a=${job##*:}
  d=jaxtouch/assets/data/$o.npz; [[ -f $W/data/$o.npz ]] && d=$W/data/$o.npz
  [[ -d $W/ckpt/$o/$a ]] && continue
  (( end - SECONDS > 60 )) || { stamp "no time for $o $a" >> "$OUT/train.log"; break; }
  stamp "train $o $a on $d" >> "$OUT/train.log"
  ( time timeout $((end - SECONDS - 15)) python3 -m jaxtouch train --object $o --arch $a --members 5 --steps 2500 \
      --seed 0 --data "$d" --out "$W/ckpt/$o/$a" --no-progress ) >> "$OUT/train.log" 2>&1
  stamp "rc=$?" >> "$OUT/train.log"
  [[ -d $W/ckpt/$o/$a ]] && tar -czf "$OUT/ckpt_$o.tgz" --exclude='.*.training' -C "$W/ckpt" "$o"
done
ls -la "$OUT" >> "$OUT/train.log"
