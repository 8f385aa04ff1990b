"""The package reads from its folders: no import runs back up a floor, none goes in a circle
(tools/import_graph.py, function-level imports counted)."""
import importlib.util
import os
import pathlib

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _tool(name: str = "import_graph"):
    spec = importlib.util.spec_from_file_location(name, ROOT / "tools" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_no_import_runs_back_up_and_no_circle():
    tool = _tool()
    assert tool.problems(tool.edges()) == []


def test_every_module_is_on_a_floor():
    tool = _tool()
    for dirpath, _, files in os.walk(tool.ROOT):
        for f in files:
            if f.endswith(".py"):
                mod = tool.module_name(os.path.join(dirpath, f))
                assert tool.floor(mod) >= 0, mod


def test_the_check_sees_an_import_that_runs_back_up_and_a_circle():
    # negative controls: a function-level import from a low floor to a high one, and a circle
    tool = _tool()
    edges = [("dem.kernel", "cli.main", 3, True)]
    assert any("runs back up" in line for line in tool.problems(edges))
    edges = [("io.runfile", "io.recording", 1, False), ("io.recording", "io.runfile", 2, True)]
    assert any(line.startswith("circle:") for line in tool.problems(edges))
    # and it reads function-level imports from the source: the CLI's own ones are there
    assert any(fn for a, b, _, fn in tool.edges() if a.startswith("cli."))


def test_scripts_use_public_names_only():
    assert _tool("public_imports").problems() == []


def test_a_private_import_in_a_script_is_found(tmp_path, monkeypatch):
    """Negative control: a script importing a private module, an underscored name and a name left
    out of ``__all__`` is reported once for each."""
    tool = _tool("public_imports")
    (tmp_path / "scaling").mkdir()
    (tmp_path / "scaling" / "bad.py").write_text(
        "from granfail.linalg import runtime\n"                    # public: a submodule
        "from granfail._version import version\n"                  # private module
        "from granfail.dem.scene import _unused\n"                 # underscored name
        "from granfail.study.ensemble import json\n"               # not in __all__
        "import granfail._version\n")
    monkeypatch.setattr(tool, "ROOT", tmp_path)
    found = tool.problems(("scaling",))
    assert [f.split(": ", 1)[1] for f in found] == [
        "from granfail._version import version", "from granfail.dem.scene import _unused",
        "from granfail.study.ensemble import json", "import granfail._version"]
