#!/usr/bin/env bash
# The benchmarks of the README on one node; results in scaling/results/.
#   jobs/bench.sh            (or: sbatch -c 2 jobs/bench.sh)
#SBATCH --job-name=granfail-bench
#SBATCH --time=02:00:00
set -euo pipefail
cd "$(dirname "$0")/.."
./setup.sh
mkdir -p scaling/results
.venv/bin/python scaling/bench_dem.py --repeat 5
.venv/bin/python scaling/bench_svd.py
