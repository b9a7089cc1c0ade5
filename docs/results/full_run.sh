#!/usr/bin/env bash
# The full experiment set behind docs/results/full/report.md: two workers side by side, one
# torch thread each (2 cores). Resumable: rerunning skips every finished cell.
# Seeds: 0 1 2 for table1, real and height; 0 1 for the lambda and ablation tables; 0 for the
# continual and semi tables (CPU budget).
set -uo pipefail  # no -e: one failed experiment must not stop a worker's others
cd "$(dirname "$0")/../.."
out=${OUT:-docs/results/full}
mkdir -p "$out"
export OMP_NUM_THREADS=1 ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
worker() {
  local i=$1
  local common=(--out "$out" --threads 1 --no-progress --worker "$i/2")
  local step
  for step in real "lambdas --seeds 0 1" figures table1 height "ablation --seeds 0 1" \
    "continual --seeds 0" "semi --seeds 0"; do
    # shellcheck disable=SC2086  # $step is an experiment name and its options
    .venv/bin/dadt experiment $step "${common[@]}" || echo "worker $i: experiment $step failed"
  done
}
worker 0 > "$out/worker0.log" 2>&1 &
worker 1 > "$out/worker1.log" 2>&1 &
wait
.venv/bin/dadt experiment report --out "$out"
