"""openmm_chain.provenance: the machine a result was made on, as the store records it."""

import cvxopt
import numba
import numpy
import openmm
import scipy

from openmm_chain import provenance
from openmm_chain._version import __version__


def test_machine_names_the_processor_and_the_libraries_that_compute():
    m = provenance.machine()
    assert list(m) == list(provenance.KEYS)
    assert all(isinstance(v, str) and v for v in m.values())
    assert (m["numpy"], m["scipy"], m["openmm"], m["numba"], m["cvxopt"]) == (
        numpy.__version__, scipy.__version__, openmm.__version__, numba.__version__,
        cvxopt.__version__)
    assert m["openmm_chain"] == __version__
    # the BLAS of SciPy (L-BFGS, the multi-column solves) and of cvxopt (CHOLMOD), by owner
    assert "scipy:" in m["blas"] and "cvxopt:" in m["blas"]


def test_numba_target_follows_numba_cpu_name(monkeypatch):
    monkeypatch.setattr(numba.config, "CPU_NAME", "sandybridge")
    assert provenance.machine()["numba_target"] == "sandybridge"
    monkeypatch.setattr(numba.config, "CPU_NAME", None)
    from llvmlite import binding

    assert provenance.machine()["numba_target"] == binding.get_host_cpu_name()


def test_differences_and_describe():
    m = provenance.machine()
    assert provenance.differences(m, dict(m)) == []
    assert provenance.differences(m, dict(m, openmm_chain="0.0")) == []  # the code itself
    assert provenance.differences(m, dict(m, cpu="other", numpy="1.0")) == ["cpu", "numpy"]
    assert provenance.differences(None, m) is None
    assert provenance.describe(None) == "not recorded"
    line = provenance.describe(m)
    assert m["cpu"] in line and f"numpy {m['numpy']}" in line and m["numba_target"] in line


def test_a_probe_that_fails_is_named_and_does_not_stop_the_description(monkeypatch):
    def broken():
        raise OSError("no threadpool information")

    monkeypatch.setattr(provenance, "_blas", broken)
    m = provenance.machine()
    assert m["blas"] == "unavailable (OSError: no threadpool information)"
    assert m["numpy"] == numpy.__version__  # the others are still found
    assert provenance.differences(m, dict(m)) == ["blas"]  # unknown is not known equal
