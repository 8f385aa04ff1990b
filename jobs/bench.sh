#!/usr/bin/env bash
# The benchmarks of the README on one node; results in scaling/results/.
#   jobs/bench.sh            (or: sbatch -c 2 jobs/bench.sh)
#SBATCH --job-name=granfail-bench
#SBATCH --time=02:00:00
set -euo pipefail
cd "$(dirname "$0")/.."
./setup.sh
mkdir -p scaling/results
# one BLAS thread, so that "one core" means one core; the packings are made once into scaling/cache/
export OPENBLAS_NUM_THREADS=1
.venv/bin/python scaling/bench_dem.py --repeat 5
.venv/bin/python scaling/bench_svd.py
# how much a core slows down while the other runs the same job: the bound on two-rank throughput
.venv/bin/python scaling/bench_cores.py
# the default method on two ranks, checked against the one-rank null dimensions and values
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
timeout 1800 mpirun -n 2 .venv/bin/python scaling/bench_svd.py --n-list 16384,65536 \
    --kinds prepared,near_failure,many_null --methods auto --json scaling/results/svd_2ranks.json --chart none \
    --compare scaling/results/svd.json
