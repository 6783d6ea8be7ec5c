#!/usr/bin/env bash
# Runs this table's remaining trainings one after another: `queue.sh LANE` reads "METHOD SEED"
# lines from runs/cw10-dagger/queue-LANE.txt (run from a checkout, one lane per core: each
# training uses one torch thread). A finished run (summary.json) is skipped, a started one
# resumed from its checkpoint, so the same command continues after an interruption.
set -uo pipefail
lane=${1:?usage: queue.sh LANE}
ecd=${ECD:-.venv/bin/ecd}  # word-split on purpose: ECD="python -m ecd_robot.cli" works
queue=runs/cw10-dagger/queue-$lane.txt
while read -r method seed; do
  [[ -z "$method" || "$method" == \#* ]] && continue
  out=runs/cw10-dagger/method=$method,seed=$seed
  if [[ -f $out/summary.json ]]; then continue; fi
  echo "$(date -Is) start $method $seed"
  if [[ -f $out/config.json ]]; then
    nice -n 5 $ecd train --resume "$out"
  else
    nice -n 5 $ecd train --config configs/cw10_dagger_ecd.yaml --method "$method" --seed "$seed" --out "$out"
  fi
  echo "$(date -Is) end $method $seed rc=$?"
done < "$queue"
