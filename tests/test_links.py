"""The repository stands alone: every link in its Markdown and every file its text names is
inside the repository, and every `docs/method.md §N` names a section that exists."""

import re
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
TEXT = (".md", ".py", ".yaml", ".yml", ".toml", ".json5", ".cfg", ".txt", ".service")


LINK = re.compile(r"!?\[[^\]]*\]\(([^)\s]+)\)")
# a Markdown file that text cites by its path (``docs/x.md``, ../x.md); a bare name
# (``results.md``) is mostly a file the product writes, so only OUTSIDE checks those
NAMED = re.compile(r"(?<![\w/.-])((?:\.\./)*(?:[\w.-]+/)+[\w-]+\.md)\b")
OUTSIDE = re.compile(r"\.\./shared|/work/|THESIS\.md|DESIGN\.md")
SECTION = re.compile(r"docs/method\.md §(\d+)")


def _tracked() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files"], cwd=REPO, capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        pytest.skip("not a git checkout")
    return [REPO / p for p in out.splitlines() if p.endswith(TEXT) or Path(p).name == "Makefile"]


def _inside(target: Path) -> bool:
    try:
        target.resolve().relative_to(REPO)
    except ValueError:
        return False
    return target.exists()


def _resolves(name: str, source: Path) -> bool:
    """A cited file name resolves from the citing file's folder or the repository root."""
    return _inside(source.parent / name) or _inside(REPO / name)


def test_every_markdown_link_stays_inside_the_repository():
    bad = []
    for path in _tracked():
        if path.suffix != ".md":
            continue
        for target in LINK.findall(path.read_text()):
            if re.match(r"^[a-z]+:", target) or target.startswith("#"):
                continue  # a web address or an anchor on the same page
            if not _inside(path.parent / target.split("#")[0]):
                bad.append(f"{path.relative_to(REPO)}: {target}")
    assert not bad, "links to nothing, or to files outside the repository:\n" + "\n".join(bad)


def test_every_file_the_text_names_is_in_the_repository():
    bad = []
    for path in _tracked():
        rel = str(path.relative_to(REPO))
        if rel == "tests/test_links.py":
            continue
        text = path.read_text(errors="replace")
        for n, line in enumerate(text.splitlines(), 1):
            if OUTSIDE.search(line):
                bad.append(f"{rel}:{n}: {line.strip()}")
            for name in NAMED.findall(line):
                if not _resolves(name, path):
                    bad.append(f"{rel}:{n}: {name}")
    assert not bad, "references to files outside the repository (or to none):\n" + "\n".join(bad)


def test_method_sections_cited_exist():
    sections = {int(m) for m in re.findall(r"^## (\d+)\.", (REPO / "docs/method.md").read_text(), re.M)}
    bad = []
    for path in _tracked():
        for n in SECTION.findall(path.read_text(errors="replace")):
            if int(n) not in sections:
                bad.append(f"{path.relative_to(REPO)}: §{n}")
    assert sections and not bad, bad
