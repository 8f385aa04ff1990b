#!/usr/bin/env bash
# A study (one ensemble per N, from a TOML study file) on this workstation, shared by P MPI ranks, then
# the tables of every N folder with results into <out>/tables.txt (<out>: the study file's out, or --out).
# Rerun-safe: the same command skips finished seeds and resumes interrupted ones from their last
# checkpoint. Ctrl-C or SIGTERM to this script reaches every rank, which checkpoints and stops; the
# exit status is then 128 + signal (0: every seed of every N done, 1: some failed or missing).
#   jobs/study.sh STUDY.toml [P [granfail study options]]
#   jobs/study.sh jobs/studies/paper.toml 2
#   jobs/study.sh jobs/studies/scaling.toml 2 --only-n 128,256 --out /scratch/scaling
set -euo pipefail
[ $# -ge 1 ] || { echo "usage: $0 STUDY.toml [P [granfail study options]]" >&2; exit 2; }
STUDY=$(realpath -- "$1")       # before the cd: a relative path names a file of the caller's folder
P=${2:-$(nproc)}
[[ "$P" =~ ^[1-9][0-9]*$ ]] || { echo "$0: P = '$P': expected a number of MPI ranks" >&2; exit 2; }
shift $(( $# >= 2 ? 2 : 1 ))
args=()                         # --out relative to the caller's folder too
while [ $# -gt 0 ]; do
  case $1 in
    --out) [ $# -ge 2 ] || { echo "$0: --out needs a folder" >&2; exit 2; }
           args+=(--out "$(realpath -m -- "$2")"); shift 2 ;;
    --out=*) args+=(--out "$(realpath -m -- "${1#--out=}")"); shift ;;
    *) args+=("$1"); shift ;;
  esac
done
cd "$(dirname "$0")/.."
./setup.sh
PY=.venv/bin/python
# the file is checked (and its out resolved) before any rank starts
plan=$("$PY" -m granfail study "$STUDY" ${args[@]+"${args[@]}"} --dry-run --json -) || exit $?
OUT=$("$PY" -c 'import json, sys; print(json.loads(sys.argv[1])["out"])' "$plan")
# one BLAS thread per rank: with P ranks on P cores, OpenBLAS's own threads oversubscribe the cores and
# spin (a 400 x 400 SVD measured 14x slower with 2 threads per rank on a loaded 2-core machine)
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} OPENBLAS_NUM_THREADS=${OPENBLAS_NUM_THREADS:-1}
cmd=("$PY" -m granfail study "$STUDY" ${args[@]+"${args[@]}"})
if [ "$P" -gt 1 ]; then
  [ "$(id -u)" -ne 0 ] || export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
  cmd=(mpirun -n "$P" "${cmd[@]}")
fi
# mpirun answers SIGTERM by killing its ranks a second later, before they can checkpoint: the signal is
# handed to the ranks (mpirun's children) instead, and mpirun ends when they do
"${cmd[@]}" & child=$!
forward() { pkill -TERM -P "$child" 2>/dev/null || kill -TERM "$child" 2>/dev/null || true; }
[ "$P" -gt 1 ] || forward() { kill -TERM "$child" 2>/dev/null || true; }
trap forward TERM INT
rc=0
while :; do
  wait "$child" && rc=0 || rc=$?
  kill -0 "$child" 2>/dev/null || break    # wait returned for a trapped signal: the study still runs
done
trap - TERM INT
# the tables of what is finished so far (the summaries alone), even after a failed seed
if [ "$rc" -lt 128 ] && [ -f "$OUT/study.json" ]; then
  mapfile -t dirs < <("$PY" -c 'import json, os, sys
d = json.load(open(sys.argv[1]))
for e in d["ensembles"]:
    if e["done"]:
        print(os.path.join(d["out"], e["folder"]))' "$OUT/study.json")
  if [ "${#dirs[@]}" -gt 0 ] && "$PY" -m granfail table "${dirs[@]}" > "$OUT/tables.txt"; then
    echo "tables: $OUT/tables.txt"
  fi
fi
exit "$rc"
