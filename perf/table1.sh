#!/usr/bin/env bash
# The paper's Table 1 on our data: every non-learned baseline and the bundled learned models (the paper's four
# and the two MAP variants) under the current protocol, as docs/results.md lists them, then one merged table.
# Each run's wall time goes to OUT/times.txt.
#
#   bash perf/table1.sh data/d6000 results/t1          # every test scene: most of a day on 2 cores
#   bash perf/table1.sh data/d6000 results/t1 100      # the generative rows on the first 100 scenes per k
#
# DATA: a dataset folder; OUT: results folder; GEN_EPISODES (optional): scenes per k for the generative rows,
# which search the coarse grid in fp32 (the discriminative models and the baselines score every episode).
# Runs two jobs at a time with one thread each (this machine has 2 cores); MCLOC_JOBS overrides. A stopped
# run resumes when the script is started again with the same arguments.
set -euo pipefail
data=${1:?dataset folder}
out=${2:?results folder}
gen_episodes=${3:-}
jobs=${MCLOC_JOBS:-2}
bench=${MCLOC_BENCH:-.venv/bin/mcloc-bench}
[ -f "$data/manifest.json" ] || { echo "table1.sh: $data is not a dataset folder (no manifest.json)" >&2; exit 2; }
mkdir -p "$out"

run() {  # name, then mcloc-bench run arguments
  local name=$1; shift
  local t0=$SECONDS
  if OMP_NUM_THREADS=1 "$bench" run "$@" --data "$data" --out "$out/$name" > "$out/$name.log" 2>&1; then
    echo "$name $((SECONDS - t0)) s" >> "$out/times.txt"
  else
    echo "$name failed (exit $?): see $out/$name.log" >> "$out/failed"
  fi
}

generative="--search coarse --workers 1 --config {\"precision\":\"fp32\"}${gen_episodes:+ --episodes $gen_episodes}"
jobs_list=(
  "uniform --model uniform"
  "context_prior --model context_prior"
  "nearest_image --model nearest_image"
  "nearest_view_coarse --model nearest_view --search coarse"
  "nearest_view_full --model nearest_view --search full"
  "disc --model disc"
  "disc_att --model disc_att"
  "gen_att --model gen_att $generative"
  "gen --model gen $generative"
  "gen_att_map --model gen_att_map $generative"
  "gen_map --model gen_map $generative"
)
for j in "${jobs_list[@]}"; do
  # shellcheck disable=SC2086  # each entry is a name and its arguments, split on spaces
  run $j &
  while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do sleep 1; done
done
wait
if [ -s "$out/failed" ]; then cat "$out/failed" >&2; rm "$out/failed"; exit 1; fi
"$bench" table "$out"/*/*/results.json --allow-mixed --out "$out/table.md" > /dev/null
echo "wrote $out/table.md"
