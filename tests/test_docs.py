"""The README and docs/ say what is there: their links resolve, the paragraphs they send a reader
to exist where they say, and the commands table names real commands and options."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer

from dhp.app.cli import app

ROOT = Path(__file__).resolve().parents[1]
PAGES = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
CODE = [p for d in ("dhp", "tasks", "examples", "benchmarks", "tests") for p in sorted((ROOT / d).rglob("*.py"))
        if p != Path(__file__).resolve()]  # this file's own examples are not references


def _flat(text: str, code: bool = False) -> str:
    """One line per file: line breaks (and in code the comment markers) gone, so a reference wrapped
    over lines reads as one."""
    return re.sub(r"\s+", " ", re.sub(r"\n\s*#+ ?", "\n", text) if code else text)


def _read_flat(path: Path) -> str:
    return _flat(path.read_text(), code=path.suffix == ".py")


def _named_paragraphs(flat: str) -> list[tuple[str, str]]:
    """``docs/NAME.md, "Lead"`` (or ``docs/NAME.md: "Lead", "Lead"``, or ``... the two paragraphs "A" and
    "B"``): the file and each paragraph named right after it."""
    found = []
    for m in re.finditer(r'docs/([A-Z]+\.md)[,:]? ((?:the two paragraphs )?(?:"[^"]+"(?:,? (?:and )?)?)+)', flat):
        found += [(m.group(1), name) for name in re.findall(r'"([^"]+)"', m.group(2))]
    return found


def _is_lead(name: str, page_text: str) -> bool:
    """Whether a page has a paragraph or part by that name, in any case: in a heading or a bold or
    italic span, or opening a line or a list item."""
    wanted = _flat(name).lower()
    page_text = re.sub(r'<a id="[^"]*"></a>', "", page_text)  # an anchor opening a paragraph is not its text
    inside = (re.findall(r"^#+ (.*)$", page_text, re.M) + re.findall(r"\*\*(.+?)\*\*", page_text, re.S)
              + re.findall(r"(?<![*\w])\*([^*\s][^*]*)\*(?![*\w])", page_text))
    opening = re.findall(r"^[*\s]*(.+)$", page_text, re.M)
    return (any(wanted in _flat(part).lower() for part in inside)
            or any(_flat(line).lower().startswith(wanted) for line in opening))


def _anchors(text: str) -> set[str]:
    """What a ``#...`` link can land on in a page: its headings (as GitHub makes their slugs) and its
    ``<a id="...">`` tags."""
    slugs = {re.sub(r"[^\w\- ]", "", h.strip().lower()).replace(" ", "-") for h in re.findall(r"^#+ (.*)$", text, re.M)}
    return slugs | set(re.findall(r'<a id="([^"]+)"></a>', text))


def test_every_relative_link_and_image_resolves():
    """Each file a link or an image names is there, and so is the anchor a link names, in its own page
    (``#...``: the README's contents list, each docs file's) or in another."""
    missing, anchors = [], {}  # a page's anchors, read once
    for page in PAGES:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            path, _, anchor = target.partition("#")
            if path.startswith(("http://", "https://")):
                continue
            there = (page.parent / path if path else page).resolve()
            if there.exists() and anchor and there not in anchors:
                anchors[there] = _anchors(there.read_text())
            if not there.exists() or (anchor and anchor not in anchors[there]):
                missing.append(f"{page.relative_to(ROOT)} -> {target}")
    assert re.findall(r"\]\(#([^)]+)\)", (ROOT / "README.md").read_text()), "the README has its contents list"
    assert not missing, missing


def test_every_docs_file_named_exists():
    named = {(p.relative_to(ROOT), f) for p in PAGES + CODE for f in re.findall(r"docs/([A-Z]+\.md)", p.read_text())}
    assert named, "the README sends readers to docs/"
    assert sorted((str(p), f) for p, f in named if not (ROOT / "docs" / f).exists()) == []


def test_every_paragraph_a_reference_names_is_in_the_file_it_names():
    """A reference like ``docs/IDENTIFICATION.md, "The bank at low grip"`` finds that paragraph there."""
    pages = {page.name: page.read_text() for page in PAGES if page.parent.name == "docs"}
    refs = [(p.relative_to(ROOT), f, name) for p in PAGES + CODE for f, name in _named_paragraphs(_read_flat(p))]
    assert len(refs) >= 10, refs
    absent = [(str(p), f, name) for p, f, name in refs if f in pages and not _is_lead(name, pages[f])]
    assert absent == []


def test_named_paragraphs_reads_wrapped_and_listed_references():
    assert _is_lead("A lead", "text\n\n**A lead** (since ...)") and _is_lead("a lead", "## The heading, a lead")
    assert _is_lead("A lead", "* A lead: a list item") and not _is_lead("A lead", "text with a lead in a sentence")
    flat = _flat('see docs/TUNING.md: the two paragraphs "A one" and\n# "B two"; docs/SPEED.md, "C"', code=True)
    assert _named_paragraphs(flat) == [("TUNING.md", "A one"), ("TUNING.md", "B two"), ("SPEED.md", "C")]


def _commands_table() -> list[str]:
    text = (ROOT / "README.md").read_text()
    table = text.split("## Commands", 1)[1].split("\n\n", 2)[1]
    return [re.match(r"\| `(dhpcar [^`]+)`", row).group(1) for row in table.splitlines()[2:]]


def test_the_readme_commands_table_names_every_command_and_only_real_options():
    group = typer.main.get_command(app)
    rows = _commands_table()
    named = {row.split()[1] for row in rows}
    assert named == set(group.commands) - {"version"}, "a command missing from the table, or one that is not there"
    wrong = []
    for row in rows:
        command = group.commands[row.split()[1]]
        options = {o for p in command.params for o in (*p.opts, *p.secondary_opts)}
        for no, flag in re.findall(r"--(\[no-\])?([a-z][a-z-]*)", row):
            for spelled in ([f"--{flag}", f"--no-{flag}"] if no else [f"--{flag}"]):
                if spelled not in options:
                    wrong.append(f"{row.split()[1]} {spelled}")
    assert wrong == []


@pytest.mark.parametrize("name", ["TUNING.md", "IDENTIFICATION.md", "ROBUSTNESS.md", "SPEED.md"])
def test_each_measurements_file_lists_its_own_paragraphs(name):
    """The contents list at the top of each file moved out of the README names and links every bold
    lead below it, each lead opened by its anchor."""
    text = (ROOT / "docs" / name).read_text()
    head, body = text.split("\n## ", 1)
    leads = [(a, m.rstrip(".:")) for a, m in re.findall(r'^(?:<a id="([^"]*)"></a>)?\*\*(.+?)\*\*', body, re.M)
             if m[:1].isupper() or m[:1] in "`0123456789"]
    assert leads and all(a and f"  * [{lead}](#{a})" in head for a, lead in leads)
