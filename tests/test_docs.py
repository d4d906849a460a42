"""The documentation builds with warnings as errors, and the docs refer only to what a
user has: no links that break on PyPI, no files outside the repository, no paths of the
machine they were written on."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = sorted([ROOT / "README.md", ROOT / "CHANGELOG.md", *(ROOT / "docs").glob("*.md"),
               *(ROOT / "docs").glob("*.rst"), *(ROOT / "examples").glob("*.ipynb")])
SOURCES = sorted([*(ROOT / "openmm_chain").glob("*.py"), *(ROOT / "scripts").glob("*.py")])


def test_sphinx_build_without_warnings(tmp_path):
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    pytest.importorskip("myst_parser")
    out = subprocess.run(
        [sys.executable, "-m", "sphinx", "-b", "html", "-W", "--keep-going", "-q",
         "-d", str(tmp_path / "doctrees"), str(ROOT / "docs"), str(tmp_path / "html")],
        capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 0, out.stderr[-4000:]
    html = tmp_path / "html"
    for page in ("api", "model", "engines", "interop", "sweeps", "reproduction",
                 "benchmarks", "examples", "citing", "changelog"):
        assert (html / f"{page}.html").is_file(), page
    api = (html / "api.html").read_text()
    assert 'id="openmm_chain.chain.make_chain"' in api  # built from the docstrings
    assert 'id="openmm_chain.plots.plot_state"' in api
    figures = {p.name for p in (html / "_images").iterdir()}
    assert {"fig1_histograms.png", "fig5_end_hub.png", "bench.png"} <= figures


def test_readme_has_no_relative_links():
    # The README is the package's page on PyPI, where relative links break.
    links = re.findall(r"\]\(([^)]+)\)", (ROOT / "README.md").read_text())
    assert [u for u in links if not re.match(r"https?://", u)] == []


@pytest.mark.parametrize("path", DOCS + SOURCES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_reference_outside_the_repository(path):
    text = path.read_text()
    outside = ["FIND" + "INGS", "shared" + "/"]  # the notes this project was built from
    machine = [r"/wo" + r"rk/", r"/ho" + r"me/", r"/ro" + r"ot/", r"/t" + r"mp/", "ven" + "v/bin"]
    found = [w for w in outside + machine if w in text]
    assert found == [], f"{path.name} refers to {found}"


def test_every_public_module_is_in_the_api_reference():
    api = (ROOT / "docs" / "api.rst").read_text()
    listed = set(re.findall(r"^\.\. automodule:: openmm_chain\.(\w+)", api, flags=re.M))
    modules = {p.stem for p in (ROOT / "openmm_chain").glob("*.py")
               if not p.stem.startswith("_")}
    missing = sorted(modules - listed)
    assert missing == [], (f"add '.. automodule:: openmm_chain.<name>' for {missing} to "
                           "docs/api.rst")
