"""The one place where granfail imports petsc4py and slepc4py.

Importing this module changes nothing: :func:`locate` finds the bindings
(in Debian's folders when they are not importable as installed) when PETSc
starts. PETSc itself is initialised on first use of :data:`PETSc` or :data:`SLEPc` (``from
granfail.linalg.runtime import PETSc``), or explicitly by :func:`init`, which the
command line calls with its ``sys.argv``-style arguments so that options such
as ``-granfail_svd_eps_monitor`` or ``-log_view`` reach the PETSc options
database. Arguments given to :func:`init` after PETSc is already running are
inserted into the database (options read only at start-up, like
``-log_view``, then have no effect; they must come before the first use).

Solver options follow the petsctools/Firedrake pattern (see
:class:`SolverOptions`): every solver configuration has an immutable mapping of
defaults; the user's options found in the database under the solver's prefix
override them; the merged set is inserted into the database only while the
solver is being configured and run, and options under the prefix that no
PETSc object consulted are reported with a warning, because a misspelt option
is otherwise silently ignored.
"""
from __future__ import annotations

import contextlib
import ctypes
import os
import re
import sys
import warnings
from types import MappingProxyType
from typing import Any, Iterable, Mapping

__all__ = ["PETSc", "SLEPc", "locate", "MIN_VERSION", "init", "initialized", "SolverOptions", "parse_petsc_args", "option_used",
           "unused_options", "environment_project_options", "PROJECT_PREFIX"]

#: where Debian installs PETSc and SLEPc with their Python bindings (python3-petsc4py, python3-slepc4py)
_DEBIAN_DIRS = {
    "PETSC_DIR": "/usr/lib/petscdir/petsc3.18/x86_64-linux-gnu-real",
    "SLEPC_DIR": "/usr/lib/slepcdir/slepc3.18/x86_64-linux-gnu-real",
}
#: the oldest PETSc/SLEPc whose Python API the package is written against
MIN_VERSION = (3, 18)


def locate() -> None:
    """Make petsc4py and slepc4py importable, and check their versions.

    Debian's bindings live under ``$PETSC_DIR``/``$SLEPC_DIR`` (or the
    Debian directories when the variables are unset), which its .pth files
    add to ``sys.path`` only when the variable is set as the interpreter
    starts. So a binding that is not importable as installed is looked up
    there and its folder appended to ``sys.path``; the environment is never
    changed. Raises ImportError with one line when a binding is missing,
    older than :data:`MIN_VERSION`, or when the two differ in version.
    """
    import importlib.metadata
    import importlib.util

    for var, module in (("PETSC_DIR", "petsc4py"), ("SLEPC_DIR", "slepc4py")):
        if importlib.util.find_spec(module) is not None:
            continue
        site = os.path.join(os.environ.get(var) or _DEBIAN_DIRS[var], "lib", "python3", "dist-packages")
        if os.path.isdir(site) and site not in sys.path:
            sys.path.append(site)
        if importlib.util.find_spec(module) is None:
            raise ImportError(f"{module} not found (install python3-{module}, or set {var})")
    import petsc4py
    import slepc4py

    versions = [tuple(int(x) for x in m.__version__.split(".")[:2]) for m in (petsc4py, slepc4py)]
    if min(versions) < MIN_VERSION or versions[0] != versions[1]:
        raise ImportError(f"petsc4py {petsc4py.__version__} and slepc4py {slepc4py.__version__}: "
                          f"need one version, at least {'.'.join(map(str, MIN_VERSION))}")


#: every option the package reads lives under this prefix
PROJECT_PREFIX = "granfail_"

_modules: dict[str, Any] = {}

_NUMBER = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


def _is_option_name(token: str) -> bool:
    return token.startswith("-") and len(token) > 1 and not _NUMBER.match(token)


def parse_petsc_args(argv: Iterable[str]) -> list[tuple[str, str | None]]:
    """Split ``-name [value]`` tokens into (name without dash, value or None).

    A token that starts with ``-`` but reads as a number (``-1e-6``) is a
    value, as in PETSc's own parser. Tokens that do not start an option and
    follow no option are an error: they would be silently ignored otherwise.
    """
    tokens = list(argv)
    pairs: list[tuple[str, str | None]] = []
    k = 0
    while k < len(tokens):
        tok = tokens[k]
        if not _is_option_name(tok):
            raise ValueError(f"PETSc-style argument {tok!r} does not follow an option name (-name value)")
        name = tok.lstrip("-")
        if k + 1 < len(tokens) and not _is_option_name(tokens[k + 1]):
            pairs.append((name, tokens[k + 1]))
            k += 2
        else:
            pairs.append((name, None))
            k += 1
    return pairs


def initialized() -> bool:
    return "PETSc" in _modules


def init(argv: Iterable[str] | None = None) -> None:
    """Start PETSc and SLEPc with ``argv`` (``sys.argv`` style: argv[0] is the program).

    Safe to call more than once: later calls insert their options into the
    running database instead.
    """
    argv = list(argv) if argv is not None else [sys.argv[0] if sys.argv else "granfail"]
    if not argv:
        argv = ["granfail"]
    options = argv[1:]
    parse_petsc_args(options)  # reject malformed input before PETSc sees it
    locate()
    if not initialized() and "petsc4py.PETSc" in sys.modules:
        # someone imported petsc4py directly: it is running, adopt it
        _modules["PETSc"] = sys.modules["petsc4py.PETSc"]
        import slepc4py

        slepc4py.init(argv)
        from slepc4py import SLEPc as _SLEPc

        _modules["SLEPc"] = _SLEPc
    if initialized():
        opts = _modules["PETSc"].Options()
        for name, value in parse_petsc_args(options):
            opts.setValue(name, "" if value is None else value)
        return
    import petsc4py

    petsc4py.init(argv)
    from petsc4py import PETSc as _PETSc
    import slepc4py

    slepc4py.init(argv)
    from slepc4py import SLEPc as _SLEPc

    _modules["PETSc"] = _PETSc
    _modules["SLEPc"] = _SLEPc


def __getattr__(name: str):
    # PEP 562: PETSc starts on first use, so that a CLI can call init(argv) first
    if name in ("PETSc", "SLEPc"):
        if not initialized():
            init()
        return _modules[name]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


# --------------------------------------------------------------------------- options database helpers

_options_used_fn = None


def _load_options_used():
    """PetscOptionsUsed from the loaded libpetsc (petsc4py 3.18 does not wrap it)."""
    global _options_used_fn
    if _options_used_fn is not None:
        return _options_used_fn or None
    _options_used_fn = False
    try:
        with open("/proc/self/maps") as fh:
            paths = {line.split()[-1] for line in fh if "/libpetsc" in line and ".so" in line}
        for path in sorted(paths):
            if os.path.basename(path).startswith("libpetsc"):
                lib = ctypes.CDLL(path)
                fn = lib.PetscOptionsUsed
                fn.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.POINTER(ctypes.c_int)]
                fn.restype = ctypes.c_int
                _options_used_fn = fn
                break
    except (OSError, AttributeError):
        _options_used_fn = False
    return _options_used_fn or None


def option_used(name: str) -> bool | None:
    """Whether a PETSc object or a query consulted option ``name`` (None: cannot tell)."""
    fn = _load_options_used()
    if fn is None:
        return None
    flag = ctypes.c_int(0)
    if fn(None, name.lstrip("-").encode(), ctypes.byref(flag)) != 0:
        return None
    return bool(flag.value)


def environment_project_options() -> list[str]:
    """The names under :data:`PROJECT_PREFIX` that ``PETSC_OPTIONS`` gives
    (PETSc splits it at white space), without their dash."""
    words = os.environ.get("PETSC_OPTIONS", "").split()
    return [w[1:] for w in words if _is_option_name(w) and w[1:].startswith(PROJECT_PREFIX)]


def unused_options(names: Iterable[str], comm=None) -> list[str]:
    """Those of ``names`` (without their dash) that nothing consulted: every
    one where PETSc never started (no solver ran to use them); on every rank
    of ``comm`` (an mpi4py communicator; collective) when given. An option
    PETSc cannot tell about (:func:`option_used` None) counts as used."""
    unused = [n for n in names if not initialized() or option_used(n) is False]
    if comm is not None:
        lists = comm.allgather(unused)
        unused = [n for n in unused if all(n in other for other in lists)]
    return unused


def option_string(value: Any) -> str:
    """A Python value as the PETSc options database spells it (True -> "true", None -> "")."""
    if value is None:
        return ""
    if isinstance(value, bool):
        return "true" if value else "false"
    return str(value)


class SolverOptions:
    """Defaults for one solver configuration, merged under the user's options.

    ``defaults`` (made immutable) holds option names relative to ``prefix``
    (``"st_type": "sinvert"`` becomes ``-<prefix>st_type sinvert``);
    ``parameters`` are caller overrides of the defaults. The user's entries in
    the PETSc options database win over both. :meth:`inserted` puts the merged
    set into the database for the duration of a ``with`` block (during which
    the caller runs ``setFromOptions`` and the solve) and removes what it put
    there afterwards.
    """

    def __init__(self, prefix: str, defaults: Mapping[str, Any], parameters: Mapping[str, Any] | None = None):
        if not prefix.startswith(PROJECT_PREFIX):
            raise ValueError(f"options prefix {prefix!r} must start with {PROJECT_PREFIX!r}")
        self.prefix = prefix
        self.defaults = MappingProxyType(dict(defaults))
        self.parameters = MappingProxyType({**self.defaults, **dict(parameters or {})})
        # the caller's own names, and those a query or a PETSc object consulted: an entry of
        # ``parameters`` nothing consulted is reported like a database option nothing used
        self._given = frozenset((parameters or {}).keys())
        self._consulted: set[str] = set()

    def user_value(self, name: str) -> str | None:
        """The user's database entry ``-<prefix><name>`` (marks it used), or None."""
        opts = _modules["PETSc"].Options() if initialized() else __getattr__("PETSc").Options()
        full = self.prefix + name
        if not opts.hasName(full):
            return None
        return opts.getString(full, "")

    def get(self, name: str, default: Any = None) -> Any:
        """The user's database entry, else the merged parameters' value, else ``default``."""
        value = self.user_value(name)
        if value is not None:
            self._consulted.add(name)  # a parameter the database overrides was not misspelt
            return value
        if name in self.parameters:
            self._consulted.add(name)
            return self.parameters[name]
        return default

    def effective(self) -> dict[str, str]:
        """The merged options as they will be seen by PETSc (for reports)."""
        PETSc_ = __getattr__("PETSc")
        opts = PETSc_.Options()
        merged = {k: option_string(v) for k, v in self.parameters.items()}
        for name, value in opts.getAll().items():
            if name.startswith(self.prefix):
                merged[name[len(self.prefix):]] = value
        return merged

    @contextlib.contextmanager
    def inserted(self):
        PETSc_ = __getattr__("PETSc")
        opts = PETSc_.Options()
        added, overridden = [], []
        for name, value in self.parameters.items():
            full = self.prefix + name
            if not opts.hasName(full):
                opts.setValue(full, option_string(value))
                added.append(full)
            else:
                overridden.append(full)
        try:
            yield self
        finally:
            for full in overridden:
                if option_used(full) is not False:
                    self._consulted.add(full[len(self.prefix):])
            for full in added:
                if option_used(full) is not False:  # None: cannot tell, so not reported
                    self._consulted.add(full[len(self.prefix):])
                opts.delValue(full)

    def warn_unused(self, ignore: Iterable[str] = ()) -> list[str]:
        """Warn about the user's options under the prefix that nothing consulted."""
        PETSc_ = __getattr__("PETSc")
        ignore = {self.prefix + name for name in ignore}
        unused = []
        for name in PETSc_.Options().getAll():
            if name.startswith(self.prefix) and name not in ignore and option_used(name) is False:
                unused.append(name)
        for name in sorted(self._given - self._consulted - {n[len(self.prefix):] for n in ignore}):
            unused.append(self.prefix + name)
        for name in unused:
            warnings.warn(f"PETSc option -{name} was not used by any solver (misspelt, or does not apply to "
                          "the selected method?)", RuntimeWarning, stacklevel=3)
        return unused
