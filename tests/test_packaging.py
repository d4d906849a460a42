"""Packaging files agree with pyproject.toml: LICENSE, citation files, the conda
environment and recipe (conda-forge names), and every module parses as Python 3.10."""

import ast
import re
from pathlib import Path

import pytest

import openmm_chain

try:  # Python >= 3.11
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same parser, as a package
    import tomli as tomllib

ROOT = Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
#: PyPI name -> conda-forge name, where they differ
CONDA_NAME = {"tables": "pytables", "matplotlib": "matplotlib-base"}


def _requirements():
    """{name: lower bound} of pyproject's run dependencies."""
    out = {}
    for req in PYPROJECT["project"]["dependencies"]:
        name, bound = re.fullmatch(r"([A-Za-z0-9_.-]+)>=([0-9.]+)", req.split(";")[0]).groups()
        out[name.lower()] = bound
    return out


def test_license_file_is_mit():
    assert (ROOT / "LICENSE").read_text().startswith("MIT License")
    assert PYPROJECT["project"]["license"] == "MIT"
    assert PYPROJECT["project"]["license-files"] == ["LICENSE"]


def test_citation_files_cite_package_and_paper():
    yaml = pytest.importorskip("yaml")
    cff = yaml.safe_load((ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["version"] == openmm_chain.__version__
    paper = cff["preferred-citation"]
    assert paper["title"] == "Prestrain-induced contraction in 1D random elastic chains"
    assert [a["family-names"] for a in paper["authors"]] == [
        "Adam", "Bagnoli", "Fanelli", "Mahadevan", "Paoletti"]
    assert paper["identifiers"][0]["value"] == "arXiv:2110.11049"
    bib = (ROOT / "CITATION.bib").read_text()
    assert "eprint        = {2110.11049}" in bib
    assert f"version = {{{openmm_chain.__version__}}}" in bib
    assert f"## [{openmm_chain.__version__}]" in (ROOT / "CHANGELOG.md").read_text()


def _conda_deps(lines):
    out = {}
    for dep in lines:
        if isinstance(dep, str):
            name, _, bound = dep.partition(" ")
            out[name] = bound.strip()
    return out


def test_conda_recipe_matches_pyproject():
    yaml = pytest.importorskip("yaml")
    jinja2 = pytest.importorskip("jinja2")
    text = jinja2.Template((ROOT / "recipe" / "meta.yaml").read_text()).render(PYTHON="python")
    recipe = yaml.safe_load(text)
    assert recipe["package"]["version"] == openmm_chain.__version__
    assert recipe["build"]["noarch"] == "python"
    assert recipe["build"]["entry_points"] == [
        f"{k} = {v}" for k, v in PYPROJECT["project"]["scripts"].items()]
    run = _conda_deps(recipe["requirements"]["run"])
    floor = PYPROJECT["project"]["requires-python"]
    assert run.pop("python") == floor
    assert run == {CONDA_NAME.get(k, k): f">={v}" for k, v in _requirements().items()}
    assert recipe["about"]["license"] == "MIT" and recipe["about"]["license_file"] == "LICENSE"


def test_conda_environment_has_every_dependency():
    yaml = pytest.importorskip("yaml")
    env = yaml.safe_load((ROOT / "environment.yml").read_text())
    assert env["channels"] == ["conda-forge"]
    deps = _conda_deps(env["dependencies"])
    for name, bound in _requirements().items():
        assert deps[CONDA_NAME.get(name, name)] == f">={bound}", name
    for name in PYPROJECT["project"]["optional-dependencies"]["dask"]:
        assert name.split(">=")[0] in deps


@pytest.mark.parametrize("path", sorted((ROOT / "openmm_chain").glob("*.py")),
                         ids=lambda p: p.name)
def test_module_parses_as_python_310(path):
    ast.parse(path.read_text(), filename=str(path), feature_version=(3, 10))
