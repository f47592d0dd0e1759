"""The documents the code cites are in the repository, and every citation resolves.

Over the tracked ``.py`` and ``.md`` files: a citation ``docs/X.md §n`` names a file of ``docs/``
and a section that file has (a ``§n`` heading, or item k of a numbered list under heading §n,
cited as §n.k); the docs are cited only in that form (not by a bare name); nothing links outside
the repository to the folder of background material it was written from; and every relative
Markdown link points at a file or folder that exists. Bare ``§n`` inside a doc refer to that doc.
"""

from __future__ import annotations

import re
import subprocess
from functools import cache
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DOCS = REPO / "docs"
# the background folder's name, spelled so that this file does not hold it either
OUTSIDE = "shared" + "/"
LEGACY = ("TOFG_SPEC", "NUPLAN_FORMAT", "PRIOR_ART", "MODELS.md", "DESIGN.md")
SECTION = r"§\d+(?:\.\d+)*"
# a citation and the sections that follow it: "docs/X.md §4, §10.5 and §10.6", "§2.1-§2.4". The
# repository's docs have upper-case names; lower-case ones under docs/ are the nuplan-devkit's
# (docs/metrics_description.md), which the code cites by their path in that repository
CITATION = re.compile(rf"(?<![\w.])docs/([A-Z][A-Z0-9_]*\.md)((?:\s*(?:,|and|-|–|/)?\s*{SECTION})*)")
HEADING = re.compile(rf"^#{{1,6}}\s+({SECTION})")
NUMBERED = re.compile(r"^(\d+)\.\s")
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def tracked(*suffixes: str) -> list[Path]:
    out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO, capture_output=True, check=True).stdout
    return sorted(REPO / name for name in out.decode().split("\0") if name.endswith(suffixes))


def text_of(path: Path) -> str:
    return path.read_text(encoding="utf-8")


@cache
def sections(doc: str) -> frozenset[str]:
    """The section numbers ``docs/<doc>`` defines: its "§n" headings, and n.k for the k-th item of a
    numbered list under heading §n."""
    found, current = set(), None
    for line in text_of(DOCS / doc).splitlines():
        heading = HEADING.match(line)
        if heading:
            current = heading.group(1)[1:]
            found.add(current)
        elif current is not None and (item := NUMBERED.match(line)):
            found.add(f"{current}.{item.group(1)}")
    return frozenset(found)


def problems_of(path: Path) -> list[str]:
    """What is wrong with the citations and links of one file."""
    text, rel = text_of(path), path.relative_to(REPO)
    out = []
    if OUTSIDE in text:
        out.append(f"{rel}: links or names the background folder ({OUTSIDE!r}); cite docs/ instead")
    for match in CITATION.finditer(text):
        doc, cited = match.group(1), re.findall(SECTION, match.group(2))
        if not (DOCS / doc).is_file():
            out.append(f"{rel}: cites docs/{doc}, which is not there")
            continue
        out += [f"{rel}: cites docs/{doc} {s}, which that doc does not have"
                for s in cited if s[1:] not in sections(doc)]
    in_docs = path.parent == DOCS
    for name in LEGACY:
        for match in re.finditer(re.escape(name), text):
            if not in_docs and text[max(0, match.start() - 5):match.start()] != "docs/":
                out.append(f"{rel}: cites {name} by a bare name; write docs/{name.split('.')[0]}.md §n")
    if in_docs:  # a doc's own "§n" (those not part of a citation of another doc) are its sections
        own = CITATION.sub("", text)
        out += [f"{rel}: refers to its own {s}, which it does not have"
                for s in sorted(set(re.findall(SECTION, own))) if s[1:] not in sections(path.name)]
    if path.suffix == ".md":
        for target in LINK.findall(text):
            if re.match(r"[a-z][a-z0-9+.-]*:", target) or target.startswith("#"):
                continue  # a URL or an anchor of this page
            local = target.split("#", 1)[0]
            if not (path.parent / local).exists():
                out.append(f"{rel}: links {target}, which does not exist")
    return out


def test_the_docs_the_code_cites_are_in_the_repository():
    for doc in ("TOFG_SPEC.md", "NUPLAN_FORMAT.md", "MODELS.md", "DESIGN.md"):
        assert (DOCS / doc).is_file(), doc
        assert sections(doc), f"docs/{doc} has no numbered (§n) sections"


@pytest.mark.parametrize("suffix", [".py", ".md"])
def test_every_citation_and_link_resolves(suffix):
    files = [f for f in tracked(suffix) if f != Path(__file__).resolve()]  # this file holds bad examples
    assert files
    problems = [p for path in files for p in problems_of(path)]
    assert not problems, "\n".join(problems)


def test_the_worked_check_the_tests_use_is_the_specs_section_9():
    spec = text_of(DOCS / "TOFG_SPEC.md")
    assert "## §9. Worked check" in spec
    for figure in ("500 nodes", "3,900 in all", "16 nodes per frame", "4 x 16 = 64"):
        assert figure in spec, figure


def test_the_checker_catches_what_it_is_for(tmp_path, monkeypatch):
    bad = tmp_path / "bad.md"
    bad.write_text("See docs/NOWHERE.md and docs/TOFG_SPEC.md §99, TOFG_SPEC.md §1, [x](missing.md), "
                   f"[y](../{OUTSIDE}docs/DESIGN.md).\n", encoding="utf-8")
    monkeypatch.setattr(Path, "relative_to", lambda self, other: self)
    found = "\n".join(problems_of(bad))
    for expected in ("docs/NOWHERE.md, which is not there", "docs/TOFG_SPEC.md §99", "by a bare name",
                     "links missing.md", "background folder"):
        assert expected in found, expected


def readme_section(title: str) -> str:
    text = text_of(REPO / "README.md")
    start = text.index(f"\n## {title}\n")
    end = text.find("\n## ", start + 1)
    return text[start:end if end >= 0 else len(text)]


def test_the_readme_layout_has_one_true_row_per_package():
    rows = {}
    for line in readme_section("Layout").splitlines():
        cells = re.match(r"^\| `([^`]+/)` \| (.*) \|$", line)
        if cells:
            assert cells.group(1) not in rows, f"two rows for {cells.group(1)}"
            rows[cells.group(1)] = cells.group(2)
    packages = {f"{p.parent.relative_to(REPO)}/" for p in tracked(".py")
                if p.parent.relative_to(REPO).parts[0] in ("tofg_data", "tofg_model", "tofg_cli")}
    assert not packages - rows.keys(), f"packages without a Layout row: {sorted(packages - rows.keys())}"
    for folder, row in rows.items():
        assert (REPO / folder).is_dir(), f"Layout names {folder}, which is not there"
        named = set(re.findall(r"`([\w.]+\.(?:py|c|sh))`", row))
        missing = [n for n in named if not (REPO / folder / n).exists()]
        assert not missing, f"Layout row {folder} names files that are not there: {missing}"
        if folder in packages:
            modules = {p.name for p in (REPO / folder).glob("*.py") if p.name != "__init__.py"}
            assert not modules - named, f"Layout row {folder} leaves out {sorted(modules - named)}"


def test_the_readme_commands_list_every_command_of_both_clis():
    from tofg_cli.data import app as data_app
    from tofg_cli.model import app as model_app

    commands = readme_section("Commands")
    for program, app in (("tofg-data", data_app), ("tofg-model", model_app)):
        for command in app.registered_commands:
            name = command.name or command.callback.__name__.replace("_", "-")
            assert re.search(rf"^{program} {name}\b", commands, re.MULTILINE), f"{program} {name}"
