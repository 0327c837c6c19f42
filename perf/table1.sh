#!/usr/bin/env bash
# The paper's Table 1 on our data: every baseline and the four bundled learned models under the current
# protocol, then one merged table. Each run's wall time goes to OUT/times.txt.
#
#   bash perf/table1.sh data/d6000 results/t1 30 2 runs
#
# DATA: a dataset folder; OUT: results folder; GEN_EPISODES and GEN_FULL_EPISODES: scenes per k for the
# generative models' coarse and full searches (the discriminative models and the non-learned baselines score
# every episode); RUNS: the folder holding gen/last.pt and gen_att/last.pt (the generative models ship no
# bundled checkpoint yet). Runs two jobs at a time (this machine has 2 cores); MCLOC_JOBS overrides.
set -euo pipefail
data=${1:?dataset folder}
out=${2:?results folder}
gen_episodes=${3:-30}
gen_full_episodes=${4:-2}
runs=${5:-runs}
jobs=${MCLOC_JOBS:-2}
bench=${MCLOC_BENCH:-.venv/bin/mcloc-bench}
mkdir -p "$out"

run() {  # name, then mcloc-bench run arguments
  local name=$1; shift
  local t0=$SECONDS
  OMP_NUM_THREADS=1 "$bench" run "$@" --data "$data" --out "$out/$name" > "$out/$name.log" 2>&1
  echo "$name $((SECONDS - t0)) s" >> "$out/times.txt"
}

jobs_list=(
  "uniform --model uniform"
  "context_prior --model context_prior"
  "nearest_image --model nearest_image"
  "nearest_view_coarse --model nearest_view --search coarse"
  "nearest_view_full --model nearest_view --search full"
  "disc --model disc"
  "disc_att --model disc_att"
  "gen_coarse --model gen --checkpoint $runs/gen/last.pt --search coarse --episodes $gen_episodes"
  "gen_att_coarse --model gen_att --checkpoint $runs/gen_att/last.pt --search coarse --episodes $gen_episodes"
  "gen_full --model gen --checkpoint $runs/gen/last.pt --search full --episodes $gen_full_episodes --figures 0"
  "gen_att_full --model gen_att --checkpoint $runs/gen_att/last.pt --search full --episodes $gen_full_episodes --figures 0"
)
for j in "${jobs_list[@]}"; do
  # shellcheck disable=SC2086
  run $j &
  while [ "$(jobs -rp | wc -l)" -ge "$jobs" ]; do sleep 1; done
done
wait
"$bench" table "$out"/*/*/results.json --allow-mixed --out "$out/table.md" > /dev/null
echo "wrote $out/table.md"
