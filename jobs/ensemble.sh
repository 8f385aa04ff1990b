#!/usr/bin/env bash
# An ensemble of seeds on this workstation, shared by P MPI ranks (each rank
# takes the next free seed), into runs/ensemble-n<N>/ (or $OUT), then its tables.
# Rerun-safe: the same command skips finished seeds and resumes interrupted
# ones from their last checkpoint (Ctrl-C or SIGTERM writes one first).
#   jobs/ensemble.sh N FIRST_SEED LAST_SEED [P [more granfail ensemble options]]
#   jobs/ensemble.sh 16 0 25 2 --set loading.t_max=3000
set -euo pipefail
cd "$(dirname "$0")/.."
[ $# -ge 3 ] || { echo "usage: $0 N FIRST_SEED LAST_SEED [P [granfail ensemble options]]" >&2; exit 2; }
N=$1; FIRST=$2; LAST=$3; P=${4:-$(nproc)}
shift $(( $# >= 4 ? 4 : 3 ))
OUT=${OUT:-runs/ensemble-n$N}
./setup.sh
# one BLAS thread per rank: with P ranks on P cores, OpenBLAS's own threads oversubscribe the cores and
# spin (a 400 x 400 SVD measured 14x slower with 2 threads per rank on a loaded 2-core machine)
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
cmd=(.venv/bin/python -m granfail ensemble --n "$N" --seeds "$FIRST-$LAST" --out "$OUT" "$@")
if [ "$P" -gt 1 ]; then
  [ "$(id -u)" -ne 0 ] || export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
  cmd=(mpirun -n "$P" "${cmd[@]}")
fi
rc=0
"${cmd[@]}" || rc=$?
# the tables of what is finished so far (the summaries alone), even after a failed seed
if [ "$rc" -lt 128 ] && .venv/bin/python -m granfail table "$OUT" > "$OUT/table.txt"; then
  echo "tables: $OUT/table.txt"
fi
exit "$rc"
