"""
The documentation's pages hold together: every relative link of every page of the site (mkdocs.yml's nav) resolves
to a file of the checkout, and every page the nav names exists. mkdocs checks the links inside docs/ itself
(``make docs``, strict); the links to the repository's own files (the measurement notes, the run records) point
outside docs/, where only this test can follow them.
"""

import pathlib
import re

import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def nav_pages(entries) -> list[str]:
    pages = []
    for entry in entries:
        for value in entry.values() if isinstance(entry, dict) else [entry]:
            pages += nav_pages(value) if isinstance(value, list) else [value]
    return pages


PAGES = nav_pages(yaml.safe_load((ROOT / "mkdocs.yml").read_text())["nav"])
LINK = re.compile(r"\]\(([^)\s]+)\)")


def test_the_nav_names_every_guide_page_and_nothing_missing():
    assert all((DOCS / page).is_file() for page in PAGES)
    guide = {f"{folder}/{path.name}" for folder in ("guide", "api") for path in (DOCS / folder).glob("*.md")}
    assert guide <= set(PAGES), sorted(guide - set(PAGES))


@pytest.mark.parametrize("page", [*PAGES, "../README.md"])
def test_every_relative_link_resolves(page):
    path = DOCS / page
    broken = []
    for target in LINK.findall(path.read_text()):
        if target.startswith(("http://", "https://", "#", "mailto:")):
            continue
        if not (path.parent / target.split("#")[0]).resolve().exists():
            broken.append(target)
    assert not broken, f"{page} links to files that do not exist: {broken}"
