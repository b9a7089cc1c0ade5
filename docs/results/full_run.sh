#!/usr/bin/env bash
# The full experiment set behind docs/results/full/report.md: two workers side by side, one
# torch thread each (2 cores). Resumable: rerunning skips every finished cell.
# Seeds: 0 1 2 for table1 and real; 0 1 for the lambda, ablation, continual and semi tables
# (CPU budget).
set -euo pipefail
cd "$(dirname "$0")/../.."
out=${OUT:-docs/results/full}
mkdir -p "$out"
export OMP_NUM_THREADS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
worker() {
  local i=$1
  local common=(--out "$out" --threads 1 --no-progress --worker "$i/2")
  .venv/bin/dadt experiment real "${common[@]}"
  .venv/bin/dadt experiment lambdas --seeds 0 1 "${common[@]}"
  .venv/bin/dadt experiment figures "${common[@]}"  # five of table1's seed-0 models
  .venv/bin/dadt experiment table1 "${common[@]}"
  .venv/bin/dadt experiment ablation --seeds 0 1 "${common[@]}"
  .venv/bin/dadt experiment continual --seeds 0 1 "${common[@]}"
  .venv/bin/dadt experiment semi --seeds 0 1 "${common[@]}"
}
worker 0 > "$out/worker0.log" 2>&1 &
worker 1 > "$out/worker1.log" 2>&1 &
wait
.venv/bin/dadt experiment report --out "$out"
