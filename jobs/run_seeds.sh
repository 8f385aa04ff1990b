#!/usr/bin/env bash
# Prepare and load one packing per seed, P at a time, each into runs/n<N>/s<seed>/.
#   jobs/run_seeds.sh N FIRST_SEED LAST_SEED [P]
# Under SLURM:  sbatch -c 8 jobs/run_seeds.sh 64 0 99 8
#SBATCH --job-name=granfail-seeds
#SBATCH --time=04:00:00
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { echo "usage: $0 N FIRST_SEED LAST_SEED [PARALLEL]" >&2; exit 2; }
N=$1; FIRST=$2; LAST=$3; P=${4:-${SLURM_CPUS_PER_TASK:-$(nproc)}}
./setup.sh
mkdir -p "runs/n$N"
seq "$FIRST" "$LAST" | xargs -P "$P" -I{} sh -c \
  ".venv/bin/python -m granfail run --n $N --seed {} --out runs/n$N/s{} --quiet > runs/n$N/s{}.log 2>&1 \
   && echo 'seed {} done' || echo 'seed {} FAILED (see runs/n$N/s{}.log)'"
