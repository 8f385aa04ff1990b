"""Builds the compiled stepping kernel (C, bound with Cython)."""
from Cython.Build import cythonize
from setuptools import Extension, setup

ext = Extension(
    "granfail._dem",
    sources=["src/granfail/_dem.pyx", "src/granfail/_dem_kernel.c"],
    include_dirs=["src/granfail"],
    # -fno-math-errno lets sqrt inline; no -ffast-math: bitwise reproducibility
    # and IEEE semantics matter more here than the last percent of speed.
    extra_compile_args=["-O3", "-fno-math-errno", "-std=c99"],
)
setup(ext_modules=cythonize([ext], compiler_directives={"language_level": "3"}))
