"""The API reference builds from the docstrings with warnings as errors (issue 32, item 4):
``sphinx-build -W --keep-going -n -b html docs/api OUT``. A public function, class, method or
exception of fishdrake without a docstring, a module on no page of the reference, a
docstring docutils cannot read, or a cross-reference to a fishdrake name that does not exist
fails it (docs/api/conf.py)."""

import importlib.util
import pathlib
import subprocess
import sys

REPO = pathlib.Path(__file__).resolve().parents[1]
SOURCE = REPO / "docs" / "api"


def _conf():
    spec = importlib.util.spec_from_file_location("fishdrake_docs_conf", SOURCE / "conf.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class _Recorder:
    def __init__(self):
        self.messages = []

    def warning(self, message, **kwargs):
        self.messages.append(message)


def test_the_api_reference_builds_with_warnings_as_errors(tmp_path):
    result = subprocess.run(
        [sys.executable, "-m", "sphinx", "-W", "--keep-going", "-n", "-q", "-b", "html", str(SOURCE),
         str(tmp_path / "html")], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0, result.stdout[-4000:] + result.stderr[-8000:]
    page = (tmp_path / "html" / "physics.html").read_text()
    # The reference holds the functions themselves, with their docstrings.
    assert 'id="fishdrake.hydrodynamics.lighthill_thrust"' in page
    assert "Instantaneous reactive thrust at the tail" in page


def test_a_public_function_without_a_docstring_is_a_warning(monkeypatch):
    conf = _conf()
    recorder = _Recorder()
    monkeypatch.setattr(conf, "_log", recorder)

    def undocumented():
        pass

    def documented():
        """Says what it does."""

    for function in (undocumented, documented):
        function.__module__, function.__qualname__ = "fishdrake.example", function.__name__
    conf._check_docstring(None, "function", "fishdrake.example.undocumented", undocumented, {}, [])
    conf._check_docstring(None, "function", "fishdrake.example.documented", documented, {}, ["Says what it does."])
    # Private, imported (defined elsewhere) and data members are not asked for one.
    conf._check_docstring(None, "function", "fishdrake.example._private", undocumented, {}, [])
    conf._check_docstring(None, "function", "fishdrake.other.undocumented", undocumented, {}, [])
    conf._check_docstring(None, "attribute", "fishdrake.example.CONSTANT", 1.0, {}, [])
    assert recorder.messages == ["missing docstring: function fishdrake.example.undocumented"]


def test_every_module_is_on_a_page(monkeypatch):
    conf = _conf()
    recorder = _Recorder()
    monkeypatch.setattr(conf, "_log", recorder)
    conf._check_every_module_listed(None)
    assert recorder.messages == []
    modules = conf._package_modules()
    assert {"fishdrake", "fishdrake.hydrodynamics", "fishdrake.study.solve", "fishdrake.hardware.run"} <= modules
    assert len(modules) == len(list((REPO / "fishdrake").rglob("*.py")))


def test_absolute_value_bars_are_text_not_substitutions():
    conf = _conf()
    lines = ["|τ|/τ_stall + |ω|/ω₀ ≤ 1, ``a | b`` as written"]
    conf._escape_bars(None, "function", "fishdrake.x", None, {}, lines)
    assert lines == ["\\|τ\\|/τ_stall + \\|ω\\|/ω₀ ≤ 1, ``a | b`` as written"]
