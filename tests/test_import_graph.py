"""The measuring tool of issue 32's first item, ``bench/import_graph.py``: it finds import
circles (including imports inside functions) and places every module of the package in a
layer of docs/architecture.md. (That the package has no circle is the lead's test, once the
circles it lists are gone.)"""

import importlib.util
import pathlib
import textwrap

REPO = pathlib.Path(__file__).resolve().parents[1]


def _tool():
    spec = importlib.util.spec_from_file_location("import_graph", REPO / "bench" / "import_graph.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _package(tmp_path, files):
    root = tmp_path / "pkg"
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(textwrap.dedent(text))
    return root


def test_a_circle_through_a_function_level_import_is_found(tmp_path):
    tool = _tool()
    root = _package(tmp_path, {
        "__init__.py": "",
        "a.py": "from pkg import b\n",
        "b.py": "def f():\n    from pkg.c import g\n    return g\n",
        "c.py": "import pkg.a\ndef g():\n    pass\n",
        "d.py": "from . import a\n",  # imports into the circle, not part of it
        "sub/__init__.py": "",
        "sub/e.py": "from ..d import a\nfrom .. import c\n",
    })
    edges = tool.import_edges(root)
    assert ("pkg.b", "pkg.c", 2, "in function f") in edges
    assert ("pkg.sub.e", "pkg.d", 1, "module level") in edges
    assert tool.circles(edges) == [["pkg.a", "pkg.b", "pkg.c"]]
    assert tool.elementary_cycles(["pkg.a", "pkg.b", "pkg.c"], edges) == [["pkg.a", "pkg.b", "pkg.c"]]


def test_no_circle_in_a_tree(tmp_path):
    tool = _tool()
    root = _package(tmp_path, {"__init__.py": "", "a.py": "from pkg import b\n", "b.py": "import os\n"})
    assert tool.circles(tool.import_edges(root)) == []


def test_every_module_of_fishdrake_has_a_layer():
    tool = _tool()
    modules = tool.module_names(REPO / "fishdrake")
    assert len(modules) == len(list((REPO / "fishdrake").rglob("*.py")))
    assert [m for m in modules if tool.layer_of(m) is None] == []
    assert tool.layer_of("fishdrake.study.solve") == tool.layer_of("fishdrake.study") == 4
    assert tool.layer_of("fishdrake.hydrodynamics") == 0 and tool.layer_of("fishdrake.cli") == 5


def test_the_package_has_no_import_circle_and_no_import_going_up():
    """Issue 32: the layers read top to bottom (docs/architecture.md), with no import,
    module-level or inside a function, going up a layer, and no circle anywhere."""
    tool = _tool()
    edges = tool.import_edges(REPO / "fishdrake")
    assert tool.circles(edges) == []
    assert tool.upward_imports(edges) == []


FUNCTION_LINE_LIMIT = 80


def _long_functions(package_dir, limit):
    import ast

    found = []
    for path in sorted(package_dir.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1  # the def line to the last, docstring included
                if lines > limit:
                    found.append((str(path.relative_to(package_dir.parent)), node.name, lines))
    return found


def test_the_length_check_finds_a_long_function(tmp_path):
    body = "".join(f"    x{i} = {i}\n" for i in range(FUNCTION_LINE_LIMIT))
    root = _package(tmp_path, {"__init__.py": "", "a.py": "def short():\n    pass\n\n\ndef long():\n" + body})
    assert _long_functions(root, FUNCTION_LINE_LIMIT) == [("pkg/a.py", "long", FUNCTION_LINE_LIMIT + 1)]


def test_no_function_of_fishdrake_is_longer_than_80_lines():
    """Issue 32: a function a reader can hold (the longest was 180 lines, MakeTailStation):
    each longer one was split into named stages."""
    assert _long_functions(REPO / "fishdrake", FUNCTION_LINE_LIMIT) == []
