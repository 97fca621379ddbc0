"""The project's documentation stands alone: every reference points at a file that exists.

Scans the tracked text files (library, tests, docs, examples, tasks, models, benchmarks, READMEs)
for paths under ``docs/`` and for relative Markdown links (with their ``#anchor``, checked against
the target's headings the way GitHub makes anchors), and builds the API reference with pdoc.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("qpctrl", "tests", "docs", "examples", "tasks", "models", "benchmarks")
SUFFIXES = {".py", ".md", ".toml"}
# Team-internal notes that never ship: no file of the project may name them (split so that this
# file does not name them either).
FOREIGN = ("DESIGN" + ".md", "REFERENCE" + ".md", "seed-paper" + ".md", "/work/" + "shared")

DOCS_PATH = re.compile(r"(?<![\w/.])docs/[\w./-]+\.(?:md|py|png)")
MD_LINK = re.compile(r"\]\(([^)\s]+)\)")


def _text_files() -> list[Path]:
    files = [ROOT / "README.md", ROOT / "CHANGELOG.md", ROOT / "pyproject.toml", ROOT / "Makefile"]
    for folder in SCANNED:
        files += [p for p in (ROOT / folder).rglob("*") if p.suffix in SUFFIXES and p.is_file()
                  and ".venv" not in p.parts and "__pycache__" not in p.parts]
    return files


def _anchor(heading: str) -> str:
    """GitHub's anchor of a Markdown heading: lower case, punctuation dropped, spaces to hyphens."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    heads = re.findall(r"^#+\s+(.*)$", md.read_text(), flags=re.MULTILINE)
    return {_anchor(h) for h in heads}


def test_anchor_rule() -> None:
    assert _anchor("5. Two arms, one object: the Uchiyama–Dauchez formulation") == (
        "5-two-arms-one-object-the-uchiyamadauchez-formulation")


def test_no_file_names_the_team_notes() -> None:
    hits = [f"{p.relative_to(ROOT)}: {name}" for p in _text_files() for name in FOREIGN
            if name in p.read_text(errors="replace")]
    assert not hits, "references to documents the project does not contain:\n" + "\n".join(hits)


def test_docs_paths_exist() -> None:
    missing = []
    for p in _text_files():
        for ref in DOCS_PATH.findall(p.read_text(errors="replace")):
            if not (ROOT / ref).exists():
                missing.append(f"{p.relative_to(ROOT)}: {ref}")
    assert not missing, "paths under docs/ that do not exist:\n" + "\n".join(missing)


def test_markdown_links_resolve() -> None:
    bad = []
    for md in [p for p in _text_files() if p.suffix == ".md"]:
        for target in MD_LINK.findall(md.read_text()):
            if re.match(r"^[a-z]+:", target):  # http:, https:, mailto:
                continue
            path, _, anchor = target.partition("#")
            dest = md if not path else (md.parent / path).resolve()
            if not dest.exists():
                bad.append(f"{md.relative_to(ROOT)}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{md.relative_to(ROOT)}: {target} (no such heading)")
    assert not bad, "broken links:\n" + "\n".join(bad)


def test_theory_covers_the_tick_and_the_pa10() -> None:
    """The headings a reader is sent to from the code exist (section numbers are cited)."""
    text = (ROOT / "docs/theory.md").read_text()
    for heading in ("## 2. The PA10-7C", "## 3. Manipulability", "## 4. Singular families",
                    "## 5. Two arms, one object", "## 6. The paper's closed-form law",
                    "## 7. The tick", "## 8. Modes and phases"):
        assert heading in text, heading


def test_api_reference_builds(tmp_path: Path) -> None:
    pytest.importorskip("pdoc", reason="pdoc is in the dev extra")
    sys.path.insert(0, str(ROOT / "docs"))
    try:
        import api
    finally:
        sys.path.remove(str(ROOT / "docs"))
    assert "qpctrl.qp.kernel" in api.public_modules()
    assert not [m for m in api.public_modules() if "._" in m]
    index = api.build(tmp_path / "docs")
    assert index.is_file()
    page = (tmp_path / "docs/qpctrl/controller.html").read_text()
    assert 'id="Controller.step"' in page  # a documented method
    assert "strictly by priority" in page  # the module docstring
    # no Sphinx role left as text (":class:`~x`" showed a stray "~"), and the roles became links
    stray = {}
    for html in (tmp_path / "docs").rglob("*.html"):
        text = re.sub(r"<pre>.*?</pre>", "", html.read_text(), flags=re.S)  # not the source views
        found = re.findall(r":(?:class|func|meth|mod|data|attr):`|<code>~", text)
        if found:
            stray[html.name] = len(found)
    assert not stray, stray
    session = (tmp_path / "docs/qpctrl/teleop/session.html").read_text()
    assert 'href="master_station.html#MasterStation"' in session  # from :class:`~...MasterStation`


def test_logs_are_loaded_without_pickle() -> None:
    """A log is numbers and fixed-width strings: nothing in the project may unpickle one."""
    flag = "allow_pickle=" + "True"
    hits = [str(p.relative_to(ROOT)) for p in _text_files() if p.suffix == ".py" and flag in p.read_text()]
    assert not hits, hits
