"""The scripts of scaling/ (and tools/) use the package through its public names only.

    python tools/public_imports.py          # every import of a private granfail name, one per line

A name is public when no part of its module path starts with an underscore
and it is a submodule or listed in its module's ``__all__``. Each import that
is not is printed as ``file:line: from M import N``; the exit status is 1 when
there is any.
"""
from __future__ import annotations

import ast
import importlib
import importlib.util
import pathlib
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
FOLDERS = ("scaling", "tools")


def _private(module: str, name: str | None) -> bool:
    if any(part.startswith("_") for part in module.split(".")) or (name or "").startswith("_"):
        return True
    if name is None:
        return False
    mod = importlib.import_module(module)
    if hasattr(mod, "__path__") and importlib.util.find_spec(f"{module}.{name}") is not None:
        return False
    return name not in getattr(mod, "__all__", ())


def problems(folders=FOLDERS) -> list[str]:
    out = []
    for folder in folders:
        for path in sorted((ROOT / folder).glob("*.py")):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module \
                        and node.module.split(".")[0] == "granfail":
                    out += [f"{path.relative_to(ROOT)}:{node.lineno}: from {node.module} import {a.name}"
                            for a in node.names if _private(node.module, a.name)]
                elif isinstance(node, ast.Import):
                    out += [f"{path.relative_to(ROOT)}:{node.lineno}: import {a.name}" for a in node.names
                            if a.name.split(".")[0] == "granfail" and _private(a.name, None)]
    return out


if __name__ == "__main__":
    found = problems()
    print("\n".join(found)) if found else None
    sys.exit(1 if found else 0)
