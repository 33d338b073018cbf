"""The README is the package's short front page: at most 200 lines, no dated measurements (those live
in docs/developers/performance.md), links that resolve; LICENSE and CITATION.cff are at the root."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")
DOI = "10.1109/TSMC.2018.2836922"
LINK = re.compile(r"\]\(([^)\s]+)\)")
GENERATED = {"reference/cli.md", "reference/configs.md", "reference/links.md"}


def test_readme_is_short():
    assert len(README.splitlines()) <= 200


def test_readme_has_no_dated_measurement():
    assert not re.search(r"\b20\d\d-\d\d-\d\d\b", README), "dated measurements belong in docs/developers/performance.md"
    assert "load average" not in README


def test_readme_is_the_long_description():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]
    assert project["readme"] == "README.md"


@pytest.mark.parametrize("page", ["README.md", *sorted(p.relative_to(ROOT).as_posix()
                                                      for p in (ROOT / "docs").rglob("*.md"))])
def test_relative_links_resolve(page: str):
    path = ROOT / page
    for target in LINK.findall(path.read_text(encoding="utf-8")):
        if re.match(r"^[a-z]+:", target) or target.startswith("#"):
            continue
        file = target.split("#", 1)[0]
        resolved = (path.parent / file).resolve()
        if page.startswith("docs/") and resolved.relative_to(ROOT / "docs").as_posix() in GENERATED:
            continue  # generated when the site is built (docs/hooks/reference.py)
        assert (path.parent / file).exists(), f"{page}: link to {target} does not resolve"


def test_readme_names_the_paper_with_its_doi():
    assert f"https://doi.org/{DOI}" in README
    assert "first-flight" in README and "docs/safety.md" in README


def test_license_is_mit():
    text = (ROOT / "LICENSE").read_text(encoding="utf-8")
    assert text.startswith("MIT License")
    assert re.search(r"Copyright \(c\) 20\d\d flightctl contributors", text)


def test_citation_cff():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text(encoding="utf-8"))
    assert cff["cff-version"] == "1.2.0"
    assert cff["type"] == "software" and cff["title"] and cff["authors"] and cff["message"]
    version = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))["project"]["version"]
    assert str(cff["version"]) == version
    paper = cff["references"][0]
    assert paper["type"] == "article" and paper["doi"] == DOI
    assert [a["family-names"] for a in paper["authors"]] == ["Santoso", "Garratt", "Anavatti"]
    assert paper["title"] == "Robust Hybrid Nonlinear Control Systems for the Dynamics of a Quadcopter Drone"
