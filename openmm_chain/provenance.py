"""What the last bits of a 2D/3D result depend on: the processor and the numerical
libraries that ran it.

Contract: :func:`machine` describes this process's machine as a dict of strings (the
processor, the CPU numba compiles for, the BLAS libraries loaded and the kernels they
picked, and the versions of the libraries that compute); :func:`describe` puts one in a
line; :func:`differences` names the keys in which two descriptions differ. The results
store records one per run (``runs.machine``), and ``scripts/recheck_study.py`` compares
the machine that made a trial with the one that recomputes it.

Why. A seed fixes a network and its prestrain everywhere, but not the last bits of its
relaxation: OpenBLAS picks its kernels for the processor (L-BFGS's dot products,
CHOLMOD's factorisations), numba compiles for it, and OpenMM's CPU platform vectorises
for it. Forcing another OpenBLAS kernel (``OPENBLAS_CORETYPE``) or another numba target
(``NUMBA_CPU_NAME``) each moved a stored trial's last bits, and at large prestrain a
last-bit difference can end in another minimum of the same network. So "bit for bit"
is a claim about one kind of machine, and a stored result says which.
"""

from __future__ import annotations

import platform
from pathlib import Path

__all__ = ["KEYS", "machine", "describe", "differences"]

#: The versions :func:`machine` records, after the processor, numba's target and the BLAS.
VERSIONS = ("python", "numpy", "scipy", "openmm", "numba", "cvxopt", "openmm_chain")
#: The keys of :func:`machine`, in the order :func:`describe` writes them.
KEYS = ("cpu", "numba_target", "blas") + VERSIONS


def _cpu_model() -> str:
    """The processor's model name (``/proc/cpuinfo`` on Linux), else what
    :func:`platform.processor` or :func:`platform.machine` says."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown"


def _numba_target() -> str:
    """The CPU numba compiles for: ``NUMBA_CPU_NAME`` where set, else LLVM's name for
    this host (``znver5``, ``skylake-avx512``, ...)."""
    import numba
    from llvmlite import binding

    return numba.config.CPU_NAME or binding.get_host_cpu_name()


def _blas() -> str:
    """Each BLAS loaded in this process, with its version and the kernels it chose for
    this processor, named by the package that ships it (numpy's, scipy's, cvxopt's)."""
    import cvxopt.cholmod  # noqa: F401  (loads cvxopt's BLAS, as the engines do)
    import numpy  # noqa: F401
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_info

    found = []
    for lib in threadpool_info():
        if lib.get("user_api") != "blas":
            continue
        owner = Path(lib.get("filepath", "")).parent.name.removesuffix(".libs") or "?"
        found.append(f"{owner}: {lib.get('internal_api')} {lib.get('version')} "
                     f"{lib.get('architecture') or ''}".rstrip())
    return "; ".join(sorted(found)) or "none found"


def machine() -> dict:
    """This machine and the numerical libraries of this process, as strings (:data:`KEYS`).

    Best effort: an entry that cannot be found out (a library that fails to import, a
    probe that fails) reads ``"unavailable (<error>)"`` rather than stopping the run
    that records it.

    Examples
    --------
    >>> m = machine()
    >>> sorted(m) == sorted(KEYS)
    True
    """
    from ._version import __version__

    def version(module):
        return lambda: __import__(module).__version__

    probes = {"cpu": _cpu_model, "numba_target": _numba_target, "blas": _blas,
              "python": platform.python_version, "numpy": version("numpy"),
              "scipy": version("scipy"), "openmm": version("openmm"),
              "numba": version("numba"), "cvxopt": version("cvxopt"),
              "openmm_chain": lambda: __version__}
    return {key: _probe(probes[key]) for key in KEYS}


def _probe(fn) -> str:
    """``fn()`` as a string, or ``"unavailable (<error>)"`` where it raises."""
    try:
        return str(fn())
    except Exception as exc:  # noqa: BLE001  (any failure: the entry says which)
        return f"unavailable ({type(exc).__name__}: {exc})"


def describe(m: dict | None) -> str:
    """One line for a :func:`machine` description (``"not recorded"`` for None, as in
    a results file from before machines were recorded)."""
    if not m:
        return "not recorded"
    versions = ", ".join(f"{k} {m[k]}" for k in VERSIONS if k in m)
    return (f"{m.get('cpu', '?')} (numba target {m.get('numba_target', '?')}); BLAS "
            f"{m.get('blas', '?')}; {versions}")


def differences(a: dict | None, b: dict | None) -> list[str] | None:
    """The keys of :data:`KEYS` in which two :func:`machine` descriptions differ (the
    package's own version left out: the code is what is being compared), or None where
    either is not recorded. An entry that could not be found out (``"unavailable
    ..."``) differs from every other, itself included: it is not known to be equal."""
    if not a or not b:
        return None
    return [k for k in KEYS if k != "openmm_chain"
            and (a.get(k) != b.get(k) or str(a.get(k)).startswith("unavailable"))]
