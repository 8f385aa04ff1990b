# granfail: the two commands of the README are `make demo` and `make test`.
PY      := .venv/bin/python
MPIRUN  := OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1 OMPI_MCA_rmaps_base_oversubscribe=1 mpirun
export PETSC_DIR ?= /usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real
export SLEPC_DIR ?= /usr/lib/slepcdir/slepc3.18/x86_64-linux-gnu-real
export OMPI_ALLOW_RUN_AS_ROOT=1
export OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1

.PHONY: setup demo test test-serial test-mpi bench clean

setup:
	@./setup.sh

demo: setup
	$(PY) -m granfail run --n 16 --seed 0 --out runs/demo

# serial suite, then the MPI tests under two ranks; either failing fails `make test`
test: setup
	$(PY) -m pytest -q -p no:cacheprovider
	$(MPIRUN) -n 2 $(PY) -m mpi4py -m pytest -q -p no:cacheprovider --color=no -m mpi tests

bench: setup
	$(PY) -m granfail bench dem
	$(PY) -m granfail bench svd

clean:
	rm -rf build src/granfail/*.so src/granfail/_dem.c.o src/granfail/_dem.c.tmp
