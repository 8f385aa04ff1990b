#!/usr/bin/env bash
# Prepare and load one packing per seed, P at a time, each into runs/n<N>/s<seed>/.
# Rerun-safe: finished seeds are skipped, interrupted ones resumed from their
# last checkpoint (SIGTERM at a wall-time limit writes one).
#   jobs/run_seeds.sh N FIRST_SEED LAST_SEED [P]
# Under SLURM:  sbatch -c 8 jobs/run_seeds.sh 64 0 99 8
#SBATCH --job-name=granfail-seeds
#SBATCH --time=04:00:00
#SBATCH --signal=TERM@120
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { echo "usage: $0 N FIRST_SEED LAST_SEED [PARALLEL]" >&2; exit 2; }
N=$1; FIRST=$2; LAST=$3; P=${4:-${SLURM_CPUS_PER_TASK:-$(nproc)}}
./setup.sh
mkdir -p "runs/n$N"
one() {  # one seed: skip, resume or run
  d="runs/n$N/s$1"
  if [ -f "$d/run.h5" ] && [ ! -d "$d/run.h5.segments" ]; then echo "seed $1 finished already"; return 0; fi
  if [ -d "$d/run.h5.segments" ]; then cmd=(resume "$d"); else cmd=(run --n "$N" --seed "$1" --out "$d"); fi
  if .venv/bin/python -m granfail "${cmd[@]}" --quiet > "$d.log" 2>&1; then echo "seed $1 done"
  else echo "seed $1 FAILED (see $d.log)"; fi
}
export -f one; export N
seq "$FIRST" "$LAST" | xargs -P "$P" -I{} bash -c 'one {}'
