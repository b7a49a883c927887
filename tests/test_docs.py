"""The API reference builds from the docstrings with warnings as errors (issue 32, item 4):
``sphinx-build -W --keep-going -n -b html docs/api OUT``. A public function, class, method or
exception of fishdrake without a docstring, a module on no page of the reference, a
docstring docutils cannot read, or a cross-reference to a fishdrake name that does not exist
fails it (docs/api/conf.py)."""

import importlib
import importlib.util
import re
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


PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
# (The rig file has a `load_cell` section too, so that prefix is not taken for the scenario.)
_FIELD_SECTIONS = ("hydro", "swim", "servo", "driver", "tail")


def _names_on(page):
    """The backticked names a page cites: ``fishdrake.x.y`` objects, ``tests/...py[::test]``
    tests and ``section.field`` scenario fields."""
    spans = re.findall(r"`([^`\n]+)`", page.read_text())
    objects = {s for s in spans if re.fullmatch(r"fishdrake(\.\w+)+", s)}
    tests = {s for s in spans if re.fullmatch(r"tests/\w+\.py(::\w+)?", s)}
    fields = {m.group(0) for s in spans
              for m in [re.fullmatch(rf"({'|'.join(_FIELD_SECTIONS)})\.\w+", s.split(":")[0].strip())] if m}
    return objects, tests, fields


def _resolves(dotted):
    parts = dotted.split(".")
    for i in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:i]))
        except ImportError:
            continue
        try:
            for part in parts[i:]:
                obj = getattr(obj, part)
        except AttributeError:
            return False
        return True
    return False


def test_the_model_page_names_what_exists():
    """Every function, test and scenario field the README and docs/*.md name in backticks
    exists, so a rename that forgets a page fails here (issue 32: "verify every name")."""
    from fishdrake.scenario import Scenario, SimulatedTail

    defaults = Scenario()
    missing = []
    counted = 0
    for page in PAGES:
        objects, tests, fields = _names_on(page)
        counted += len(objects) + len(tests) + len(fields)
        missing += [f"{page.name}: {name}" for name in sorted(objects) if not _resolves(name)]
        for name in sorted(tests):
            path, _, test = name.partition("::")
            text = (REPO / path).read_text() if (REPO / path).is_file() else None
            if text is None or (test and not re.search(rf"^def {test}\(", text, flags=re.M)):
                missing.append(f"{page.name}: {name}")
        for name in sorted(fields):
            section, field = name.split(".")
            holder = SimulatedTail() if section == "driver" else getattr(defaults, section)
            if not hasattr(holder, field):
                missing.append(f"{page.name}: {name}")
    model_objects, model_tests, _ = _names_on(REPO / "docs" / "model.md")
    assert len(model_objects) >= 30 and len(model_tests) >= 30, "the model page's table lost its rows"
    assert counted and missing == []


# Pages the README links that other issues' branches write (26: numerics, 28: the study,
# 30: energy). Their links are held to exist once the pages are merged: delete a name here
# when its page is in the repository.
PAGES_WRITTEN_ELSEWHERE = set()


def _github_anchor(heading):
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors_of(path):
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)
    return {_github_anchor(line.lstrip("#")) for line in text.splitlines() if line.startswith("#")}


def test_every_relative_link_of_the_docs_lands_on_a_file_and_heading():
    """Each ``[text](path#anchor)`` of the README and docs/*.md names a file of the repository
    and, with an anchor, one of its headings."""
    broken = []
    for page in PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"[a-z]+:", target):
                continue  # an address, not a file of the repository
            path, _, anchor = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            name = file.relative_to(REPO).as_posix() if file.is_relative_to(REPO) else str(file)
            if not file.exists():
                if name not in PAGES_WRITTEN_ELSEWHERE:
                    broken.append(f"{page.name}: {target}")
            elif anchor and anchor not in _anchors_of(file):
                broken.append(f"{page.name}: {target} (no such heading)")
    assert broken == []
