"""The hardware facts the code cites live in the repository: every section of docs/hardware.md
cited (by its anchor) in the code, tests, rig files and README is a heading of that page, and nothing
cites a file outside the repository."""

import pathlib
import re

REPO = pathlib.Path(__file__).resolve().parents[1]
PAGE = REPO / "docs" / "hardware.md"
CITING = [*REPO.glob("fishdrake/**/*.py"), *REPO.glob("tests/*.py"), *REPO.glob("hw/**/*"), REPO / "README.md"]


def _anchor(heading):
    """GitHub's anchor for a Markdown heading: lower case, punctuation dropped, spaces to '-'."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors():
    return {_anchor(line.lstrip("#")) for line in PAGE.read_text().splitlines() if line.startswith("#")}


def test_anchor_rule_matches_githubs():
    assert _anchor("Protocol 2.0") == "protocol-20"
    assert _anchor("The load cell: HX711 and an Arduino Uno") == "the-load-cell-hx711-and-an-arduino-uno"
    assert _anchor("Load-cell stream") == "load-cell-stream"


def test_every_cited_section_exists():
    anchors = _anchors()
    cited = {}
    for path in CITING:
        if path.is_file() and path.suffix in (".py", ".md", ".yaml", ".ino"):
            for anchor in re.findall(r"docs/hardware\.md#([\w\-]+)", path.read_text(errors="replace")):
                cited.setdefault(anchor, []).append(path.relative_to(REPO).as_posix())
    assert cited, "no citations found"
    missing = {a: files for a, files in cited.items() if a not in anchors}
    assert not missing, f"cited sections not in docs/hardware.md: {missing}"


def test_nothing_cites_a_hardware_reference_outside_the_repository():
    offenders = [path.relative_to(REPO).as_posix() for path in CITING
                 if path.is_file() and path.suffix in (".py", ".md", ".yaml", ".ino")
                 and "reference/" + "hardware.md" in path.read_text(errors="replace")]
    assert offenders == []


def test_every_source_is_a_public_address():
    text = PAGE.read_text()
    sources = text.split("## Sources", 1)[1].split("\n## ", 1)[0]
    keys = re.findall(r"^- \*\*\[(\w+)\]\*\*", sources, flags=re.M)
    assert {"XM430", "P2", "SDK", "HX711", "THESIS"} <= set(keys)
    for key in keys:
        entry = sources.split(f"**[{key}]**", 1)[1].split("\n- ", 1)[0]
        assert key == "THESIS" or re.search(r"<https://[^>]+>", entry), key
        assert f"[{key}]" in text.split("## Sources", 1)[1].split("\n## ", 1)[1], f"[{key}] never cited"
