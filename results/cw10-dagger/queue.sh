#!/usr/bin/env bash
# Runs this table's remaining trainings one after another: `queue.sh LANE` runs, from a checkout,
# the first "METHOD SEED" line of runs/cw10-dagger/queue-LANE.txt that has no summary yet, then
# reads the file again (so lines can be added or reordered while it runs). One lane per core:
# each training uses one torch thread. A started run is resumed from its checkpoint, so the same
# command continues after an interruption; a run that fails is noted in FAILED and skipped.
set -uo pipefail
lane=${1:?usage: queue.sh LANE}
ecd=${ECD:-.venv/bin/ecd}  # word-split on purpose: ECD="python -m ecd_robot.cli" works
queue=runs/cw10-dagger/queue-$lane.txt
failed=runs/cw10-dagger/FAILED
touch "$failed"
# summary.json is rewritten after every task; only its "finished": true marks a whole run.
finished() { grep -qs '"finished": true' "$1/summary.json"; }
next() {
  while read -r method seed; do
    [[ -z "$method" || "$method" == \#* ]] && continue
    finished runs/cw10-dagger/method=$method,seed=$seed && continue
    grep -qx "$method $seed" "$failed" && continue
    echo "$method $seed"
    return
  done < "$queue"
}
while job=$(next) && [[ -n "$job" ]]; do
  read -r method seed <<< "$job"
  out=runs/cw10-dagger/method=$method,seed=$seed
  echo "$(date -Is) start $method $seed"
  if [[ -f $out/config.json ]]; then
    nice -n 5 $ecd train --resume "$out"
  else
    nice -n 5 $ecd train --config configs/cw10_dagger_ecd.yaml --method "$method" --seed "$seed" --out "$out"
  fi
  rc=$?
  echo "$(date -Is) end $method $seed rc=$rc"
  if [[ $rc == 130 ]]; then break; fi  # interrupted (Ctrl-C, SIGTERM): resumable, stop here
  finished "$out" || echo "$method $seed" >> "$failed"
done
