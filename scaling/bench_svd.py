"""Benchmark of the smallest singular triplets of DEM stiffness matrices
(granfail bench svd); writes scaling/results/svd.json and its chart unless
--json / --chart are given. PETSc options (-granfail_svd_...) pass through.
"""
import os
import sys

from granfail.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    results = os.path.join("scaling", "results")
    os.makedirs(results, exist_ok=True)
    if "--json" not in args:
        args += ["--json", os.path.join(results, "svd.json")]
    if "--chart" not in args:
        args += ["--chart", os.path.join(results, "svd_error_vs_time.png")]
    sys.exit(main(["bench", "svd", *args]))
