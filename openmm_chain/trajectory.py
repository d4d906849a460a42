"""Trajectories of a relaxation through mdtraj: topology, writer, reader, figure.

Contract:

* :func:`chain_topology` - an ``mdtraj.Topology`` with one atom per mass (element
  "virtual site", residue ``MAS``) and one bond per spring.
* :class:`TrajectoryWriter` - writes frames of 1D positions (nm) to HDF5 (PyTables,
  the default: ``.h5``, with topology and times) or DCD (``.dcd``: coordinates only). The
  path is checked when the writer is made (before any work: a missing folder, or an
  existing file without ``overwrite``, raise ``ValueError``); frames go to a temporary
  file in the same folder that is renamed onto the path only by :meth:`close`, so an error
  never leaves a half-written file behind.
* :func:`read_trajectory` - ``(times, positions)``: times in ps, positions (frames, n)
  in nm as float64 (values are float32-exact: mdtraj stores float32, so compute
  observables from the in-memory double positions of the relaxed state, not from here).
* :func:`plot_relaxation` - positions against time for a subset of masses.

Relaxations write through :class:`~openmm_chain.reporters.TrajectoryReporter`: the
start, the damped-dynamics frames every ``report_interval`` steps, each Newton step and
the final (equilibrium) state; the frames after the dynamics are stamped one report
interval apart: placeholder times that keep the times increasing, not times the
dynamics reached.

Units: nm and ps (mdtraj's HDF5 units; DCD stores Angstrom, converted here).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ._validate import check_array, check_choice, check_int, check_output_path

__all__ = ["chain_topology", "TrajectoryWriter", "read_trajectory", "plot_relaxation",
           "FORMATS"]

#: File formats by extension.
FORMATS = {".h5": "hdf5", ".hdf5": "hdf5", ".dcd": "dcd"}


def _format_of(name: str, path: Path) -> str:
    ext = path.suffix.lower()
    check_choice(f"{name} extension", ext, tuple(FORMATS))
    return FORMATS[ext]


def chain_topology(chain):
    """One atom per mass, one bond per spring (parallel springs give repeated bonds).

    Examples
    --------
    >>> from openmm_chain.chain import make_chain
    >>> from openmm_chain.networks import nearest_neighbour
    >>> top = chain_topology(make_chain(nearest_neighbour(4), 0.5, rng=1))
    >>> top.n_atoms, top.n_bonds
    (4, 3)
    """
    import mdtraj as md

    top = md.Topology()
    mdchain = top.add_chain()
    residue = top.add_residue("MAS", mdchain)
    atoms = [top.add_atom(f"M{i}", md.element.virtual, residue) for i in range(chain.n)]
    for i, j in chain.edges:
        top.add_bond(atoms[int(i)], atoms[int(j)])
    return top


class TrajectoryWriter:
    """Write 1D frames of ``chain`` to ``path``; nothing appears at ``path`` before
    :meth:`close`.

    Parameters
    ----------
    path : path-like
        ``.h5``/``.hdf5`` (HDF5, default) or ``.dcd``.
    chain : Chain
    overwrite : bool
        Replace an existing file.

    Raises
    ------
    ValueError
        Unknown extension, missing folder, or existing file without ``overwrite``.
    """

    def __init__(self, path, chain, *, overwrite: bool = False):
        path = Path(os.fspath(path))
        self.format = _format_of("trajectory", path)
        self.path = check_output_path("trajectory", path, overwrite=overwrite)
        self.n = chain.n
        self._chain = chain
        self._file = None
        self._tmp = None
        self.frames = 0

    def _open(self):
        from mdtraj.formats import DCDTrajectoryFile, HDF5TrajectoryFile

        parent = self.path.parent if str(self.path.parent) else Path(".")
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.stem}.", suffix=self.path.suffix,
                                   dir=parent)
        os.close(fd)
        os.unlink(tmp)  # the format libraries want to create the file themselves
        self._tmp = Path(tmp)
        if self.format == "hdf5":
            self._file = HDF5TrajectoryFile(str(self._tmp), mode="w")
            self._file.topology = chain_topology(self._chain)
        else:
            self._file = DCDTrajectoryFile(str(self._tmp), mode="w")

    def write(self, x, time: float) -> None:
        """Append one frame: positions ``x`` (n,) nm at ``time`` ps."""
        x = check_array("x", x, shape=(self.n,))
        if self._file is None:
            self._open()
        xyz = np.zeros((1, self.n, 3), dtype=np.float32)
        xyz[0, :, 0] = x
        if self.format == "hdf5":
            self._file.write(coordinates=xyz, time=np.array([time], dtype=np.float32))
        else:
            self._file.write(xyz * 10.0)  # DCD stores Angstrom
        self.frames += 1

    def close(self) -> Path:
        """Finish the file and move it onto ``path``."""
        if self._file is None:
            self._open()
        self._file.close()
        os.replace(self._tmp, self.path)
        self._file = self._tmp = None
        return self.path

    def abort(self) -> None:
        """Drop the temporary file (on error); ``path`` is left untouched."""
        if self._file is not None:
            try:
                self._file.close()
            finally:
                if self._tmp is not None and self._tmp.exists():
                    self._tmp.unlink()
        self._file = self._tmp = None

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        else:
            self.abort()
        return False


def read_trajectory(path):
    """Read a trajectory written by :class:`TrajectoryWriter`.

    Returns
    -------
    times : ndarray, shape (frames,), ps
        NaN for DCD (the format stores no times).
    positions : ndarray, shape (frames, n), nm, float64 (float32-exact)
    """
    from mdtraj.formats import DCDTrajectoryFile, HDF5TrajectoryFile

    path = Path(os.fspath(path))
    fmt = _format_of("path", path)
    if not path.is_file():
        raise ValueError(f"path: expected an existing trajectory file, found {str(path)!r}")
    if fmt == "hdf5":
        with HDF5TrajectoryFile(str(path), mode="r") as f:
            frames = f.read()
        times = np.asarray(frames.time, dtype=float)
        xyz = np.asarray(frames.coordinates, dtype=float)
    else:
        with DCDTrajectoryFile(str(path), mode="r") as f:
            xyz, _, _ = f.read()
        xyz = np.asarray(xyz, dtype=float) / 10.0
        times = np.full(xyz.shape[0], np.nan)
    return times, xyz[:, :, 0].copy()


def read_topology(path):
    """The mdtraj Topology stored in an HDF5 trajectory."""
    from mdtraj.formats import HDF5TrajectoryFile

    with HDF5TrajectoryFile(os.fspath(path), mode="r") as f:
        return f.topology


def plot_relaxation(times, positions, path, *, masses: int = 24, overwrite: bool = False,
                    title: str | None = None):
    """Positions against time for ``masses`` evenly chosen masses (matplotlib, Agg).

    Parameters
    ----------
    times : array_like, shape (frames,), ps
        NaN times (DCD) are replaced by the frame index.
    positions : array_like, shape (frames, n), nm
    path : path-like
        Image file (any matplotlib format), checked before drawing.
    masses : int
        How many masses to draw.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    path = check_output_path("plot", path, overwrite=overwrite)
    positions = check_array("positions", positions, shape=(None, None))
    times = np.asarray(times, dtype=float)
    if times.shape != (positions.shape[0],):
        raise ValueError(f"times: expected shape ({positions.shape[0]},), found {times.shape}")
    if np.any(~np.isfinite(times)):
        times = np.arange(positions.shape[0], dtype=float)
    masses = check_int("masses", masses, minimum=1)
    n = positions.shape[1]
    pick = np.unique(np.linspace(0, n - 1, min(masses, n)).round().astype(int))
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(times, positions[:, pick], lw=0.8)
    ax.set_xlabel("time (ps; after the dynamics: Newton steps, placeholder times)")
    ax.set_ylabel("position x (nm)")
    ax.set_title(title or f"relaxation of {len(pick)} of {n} masses")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
