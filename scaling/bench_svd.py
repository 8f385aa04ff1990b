"""Benchmark of the smallest singular triplets of DEM stiffness matrices; see granfail.bench_svd."""
import sys

from granfail.bench_svd import main

if __name__ == "__main__":
    sys.exit(main())
