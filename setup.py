"""Builds the compiled stepping kernel (C, bound with Cython)."""
from Cython.Build import cythonize
from setuptools import Extension, setup

ext = Extension(
    "granfail.dem._dem",
    sources=["src/granfail/dem/_dem.pyx", "src/granfail/dem/_dem_kernel.c", "src/granfail/dem/_dem_threads.c"],
    include_dirs=["src/granfail/dem"],
    # -fno-math-errno lets sqrt inline; no -ffast-math: bitwise reproducibility
    # and IEEE semantics matter more here than the last percent of speed.
    # -fopenmp: the threaded stepping path (_dem_threads.c), bitwise equal to the serial one
    extra_compile_args=["-O3", "-fno-math-errno", "-std=c99", "-fopenmp"],
    extra_link_args=["-fopenmp"],
)
setup(ext_modules=cythonize([ext], compiler_directives={"language_level": "3"}))
