"""The example notebooks run, top to bottom, in a fresh kernel (so they never rot).

Each is executed with nbclient in a temporary folder (the files they write stay there);
an exception in any cell, including the notebooks' own ``assert`` checks, fails the test.
"""

import os
import sys
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
NOTEBOOKS = sorted(EXAMPLES.glob("*.ipynb"))


def test_the_three_examples_are_there():
    assert [p.name for p in NOTEBOOKS] == ["01_quick_start.ipynb", "02_openmm_interop.ipynb",
                                           "03_sweep_pandas.ipynb"]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, tmp_path, monkeypatch):
    # the kernel imports the package from this checkout, installed or not
    root = str(EXAMPLES.parent)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        p for p in (root, os.environ.get("PYTHONPATH")) if p))
    monkeypatch.delenv("MPLBACKEND", raising=False)  # the kernel's inline backend
    # a kernelspec that says "python" gets this interpreter
    monkeypatch.setenv("PATH", os.pathsep.join([str(Path(sys.executable).parent),
                                                os.environ.get("PATH", "")]))
    nb = nbformat.read(path, as_version=4)
    t0 = time.perf_counter()
    nbclient.NotebookClient(nb, timeout=120, kernel_name="python3",
                            resources={"metadata": {"path": str(tmp_path)}}).execute()
    figures = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])
               if "image/png" in o.get("data", {})]
    if path.stem != "02_openmm_interop":
        assert figures, "expected the notebook to show a figure"
    print(f"{path.name}: {time.perf_counter() - t0:.1f} s")
