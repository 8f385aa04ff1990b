"""Stepping-speed benchmark of the DEM kernel (granfail bench dem); writes
scaling/results/dem.json unless --json is given.

    .venv/bin/python scaling/bench_dem.py [--n-list 16,256,4096,65536] [--repeat 5]
"""
import os
import sys

from granfail.cli import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--json" not in args:
        os.makedirs(os.path.join("scaling", "results"), exist_ok=True)
        args += ["--json", os.path.join("scaling", "results", "dem.json")]
    sys.exit(main(["bench", "dem", *args]))
