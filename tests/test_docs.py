"""The manual's promises that can rot: recipe comments point at docs headings and files that exist,
the README stays a short manual, no docs heading is named after a tracker entry, and no module of
the package outgrows 450 lines."""
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
RECIPES = sorted((ROOT / "ks_torchrl" / "recipes").glob("*.yaml"))
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _headings(path: Path) -> list[str]:
    text = re.sub(r"```.*?```", "", path.read_text(), flags=re.S)   # not the comments of code blocks
    return [line.lstrip("#").strip() for line in text.splitlines() if line.startswith("#")]


def _comments(path: Path) -> str:
    return " ".join(line.split("#", 1)[1].strip() for line in path.read_text().splitlines() if "#" in line)


@pytest.mark.parametrize("recipe", RECIPES, ids=lambda p: p.stem)
def test_recipe_comments_point_at_places_that_exist(recipe):
    text = _comments(recipe)
    for doc, heading in re.findall(r"\((README\.md|docs/[\w/]+\.md)[,;]\s*\"([^\"]+)\"", text):
        assert (ROOT / doc).is_file(), f"{recipe.name}: {doc} does not exist"
        assert any(h.startswith(heading) for h in _headings(ROOT / doc)), f"{recipe.name}: no heading {heading!r} in {doc}"
    for path in re.findall(r"\b(ks_torchrl/[\w/]+\.\w+|docs/[\w/]+\.md)", text):
        assert (ROOT / path).exists(), f"{recipe.name}: {path} does not exist"
    assert "README" not in text.replace("README.md", ""), f"{recipe.name}: name a README file and heading"


def test_the_readme_is_a_short_manual():
    lines = (ROOT / "README.md").read_text().splitlines()
    assert len(lines) <= 200
    assert max(map(len, lines)) <= 200
    fences = [i for i, line in enumerate(lines) if line.startswith("```")]
    code = [line for start, end in zip(fences[::2], fences[1::2]) for line in lines[start + 1:end]]
    assert code and max(map(len, code)) <= 100


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.name)
def test_no_heading_is_named_after_a_tracker_entry(doc):
    bad = [h for h in _headings(doc) if re.search(r"\bissues?\s*#?\d+", h, flags=re.I)]
    assert not bad, bad


def test_no_module_outgrows_450_lines():
    sizes = {p.relative_to(ROOT): len(p.read_text().splitlines()) for p in (ROOT / "ks_torchrl").rglob("*.py")}
    assert {p: n for p, n in sizes.items() if n > 450} == {}
