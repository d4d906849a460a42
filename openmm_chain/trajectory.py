"""Trajectories of a relaxation through mdtraj: topology, writer, reader, figure.

Contract:

* :func:`chain_topology` - an ``mdtraj.Topology`` with one atom per mass (element
  "virtual site", residue ``MAS``) and one bond per spring.
* :class:`TrajectoryWriter` - writes frames of positions (nm), (n,) or (n, d), to HDF5 (PyTables,
  the default: ``.h5``, with topology and times) or DCD (``.dcd``: coordinates only). The
  path is checked when the writer is made (before any work: a missing folder, or an
  existing file without ``overwrite``, raise ``ValueError``); frames go to a temporary
  file in the same folder that is renamed onto the path only by :meth:`close`, so an error
  never leaves a half-written file behind.
* :func:`read_trajectory` - ``(times, positions)``: times in ps, positions (frames, n)
  (or (frames, n, d) with ``dim=d``) in nm as float64 (values are float32-exact: mdtraj
  stores float32, so compute observables from the in-memory double positions of the
  relaxed state, not from here).
* :func:`write_topology` - a PDBx/mmCIF file of the masses and springs, the topology
  file beside a DCD (which holds coordinates only) that VMD, PyMOL, nglview and
  ``mdtraj.load(dcd, top=cif)`` read. PDBx, not PDB: PDB's fixed columns stop at
  9999.999 Angstrom (1000 nm), and positions reach 5N nm (1e5 Angstrom at N = 2000);
  mmCIF has no such limit, so coordinates are written as they are, unscaled.
  :class:`TrajectoryWriter` writes it for every DCD (``run.dcd`` -> ``run.cif``).
* :func:`plot_relaxation` - positions against time for a subset of masses.

Relaxations write through :class:`~openmm_chain.reporters.TrajectoryReporter`: the
start, the damped-dynamics frames every ``report_interval`` steps, each Newton step and
the final (equilibrium) state; the frames after the dynamics are stamped one report
interval apart: placeholder times that keep the times increasing, not times the
dynamics reached.

Units: nm and ps (mdtraj's HDF5 units; DCD stores Angstrom, converted here).
Files hold 3D coordinates: a chain on the line has y = z = 0, a 2D network z = 0
(:func:`padded_xyz`).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

from ._validate import check_array, check_choice, check_int, check_output_path
from .errors import TrajectoryFileError

__all__ = ["chain_topology", "TrajectoryWriter", "read_trajectory", "plot_relaxation",
           "padded_xyz", "write_topology", "topology_path", "FORMATS"]

#: File formats by extension.
FORMATS = {".h5": "hdf5", ".hdf5": "hdf5", ".dcd": "dcd"}


def _format_of(name: str, path: Path) -> str:
    ext = path.suffix.lower()
    check_choice(f"{name} extension", ext, tuple(FORMATS))
    return FORMATS[ext]


def padded_xyz(x, n: int) -> np.ndarray:
    """Positions ``(n,)`` or ``(n, d)``, d <= 3, as ``(n, 3)`` with zeros in the missing axes.

    Examples
    --------
    >>> padded_xyz([[1.0, 2.0]], 1)
    array([[1., 2., 0.]])
    """
    x = np.asarray(x, dtype=float)
    if x.ndim == 1:
        x = x[:, None]
    if x.ndim != 2 or x.shape[0] != n or not 1 <= x.shape[1] <= 3:
        raise ValueError(f"x: expected an array of shape ({n},) or ({n}, d) with d in 1..3, "
                         f"found shape {np.shape(x)}")
    check_array("x", x, shape=(n, None))  # finite
    out = np.zeros((n, 3))
    out[:, : x.shape[1]] = x
    return out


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
    """Write frames of ``chain`` to ``path``; nothing appears at ``path`` before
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
        # A DCD holds coordinates only: its topology file goes beside it (checked now).
        self.topology_path = (check_output_path("trajectory topology", topology_path(path),
                                                overwrite=overwrite)
                              if self.format == "dcd" else None)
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
        """Append one frame: positions ``x`` (n,) or (n, d) nm at ``time`` ps."""
        xyz = padded_xyz(x, self.n)[None].astype(np.float32)
        if self._file is None:
            self._open()
        if self.format == "hdf5":
            self._file.write(coordinates=xyz, time=np.array([time], dtype=np.float32))
        else:
            self._file.write(xyz * 10.0)  # DCD stores Angstrom
        self.frames += 1

    def close(self) -> Path:
        """Finish the file and move it onto ``path``."""
        if self._file is None:
            self._open()
        try:
            self._file.close()
            if self.topology_path is not None:
                write_topology(self.topology_path, self._chain, overwrite=True)
            os.replace(self._tmp, self.path)
        except BaseException:
            # e.g. the topology file could not be written: no half-made output is left
            # (the temporary trajectory goes, ``path`` is untouched)
            self._tmp.unlink(missing_ok=True)
            raise
        finally:
            self._file = None
        self._tmp = None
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


def read_trajectory(path, *, dim: int = 1):
    """Read a trajectory written by :class:`TrajectoryWriter`.

    Parameters
    ----------
    path : path-like
    dim : {1, 2, 3}
        Dimension of the chain: how many coordinates to return.

    Returns
    -------
    times : ndarray, shape (frames,), ps
        NaN for DCD (the format stores no times).
    positions : ndarray, shape (frames, n) for ``dim = 1``, else (frames, n, dim), nm,
        float64 (float32-exact)

    Raises
    ------
    ValueError
        If ``path`` has an unknown extension or does not exist.
    TrajectoryFileError
        If the file is truncated (a DCD holding fewer frames than its header counts),
        damaged or not a trajectory of that format; the message names the file.
    """
    from mdtraj.formats import DCDTrajectoryFile, HDF5TrajectoryFile

    dim = check_int("dim", dim, minimum=1, maximum=3)

    path = Path(os.fspath(path))
    fmt = _format_of("path", path)
    if not path.is_file():
        raise ValueError(f"path: expected an existing trajectory file, found {str(path)!r}")
    if fmt == "hdf5":
        try:
            with HDF5TrajectoryFile(str(path), mode="r") as f:
                frames = f.read()
            times = np.asarray(frames.time, dtype=float)
            xyz = np.asarray(frames.coordinates, dtype=float)
        except Exception as exc:  # PyTables raises HDF5ExtError, NoSuchNodeError, ...
            raise _unreadable(path, "HDF5", exc) from None
    else:
        expected = _dcd_header_frames(path)
        try:
            with DCDTrajectoryFile(str(path), mode="r") as f:
                xyz, _, _ = f.read()
        except Exception as exc:  # mdtraj: OSError "Could not open file"
            raise _unreadable(path, "DCD", exc) from None
        if expected and xyz.shape[0] != expected:
            raise TrajectoryFileError(
                f"trajectory {str(path)!r} is truncated: its DCD header counts {expected} "
                f"frames but the file holds {xyz.shape[0]} complete frame(s) "
                f"({path.stat().st_size} bytes); expected a complete file. Write it again.")
        xyz = np.asarray(xyz, dtype=float) / 10.0
        times = np.full(xyz.shape[0], np.nan)
    return times, (xyz[:, :, 0] if dim == 1 else xyz[:, :, :dim]).copy()


def _unreadable(path, kind, exc) -> TrajectoryFileError:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    reason = f"{type(exc).__name__}: {lines[-1]}" if lines else type(exc).__name__
    return TrajectoryFileError(
        f"trajectory {str(path)!r} is not a readable {kind} trajectory (damaged, truncated "
        f"or another kind of file; {reason}); expected a file written by "
        "TrajectoryWriter or an OpenMM reporter.")


def _dcd_header_frames(path) -> int:
    """Frame count in a DCD header (0 if the header does not say: then nothing is checked).

    The first record is 84 bytes, framed by its length as int32, and starts with
    ``CORD`` and the frame count (CHARMM/NAMD layout, either byte order).
    """
    import struct

    with open(path, "rb") as fh:
        head = fh.read(12)
    for order in "<>":
        if len(head) == 12 and struct.unpack(order + "i", head[:4])[0] == 84 \
                and head[4:8] == b"CORD":
            return max(0, struct.unpack(order + "i", head[8:12])[0])
    return 0


def topology_path(trajectory) -> Path:
    """Where the topology file of a DCD trajectory goes: same name, ``.cif``."""
    return Path(os.fspath(trajectory)).with_suffix(".cif")


def write_topology(path, model, positions=None, *, overwrite: bool = False) -> Path:
    """Write the masses and springs of ``model`` as a PDBx/mmCIF file.

    Parameters
    ----------
    path : path-like
        ``.cif`` file (checked before writing; written whole or not at all).
    model : Chain or ChainSystem
        Its atoms and bonds (:func:`~openmm_chain.openmm_system.openmm_topology`).
    positions : array_like or Quantity, shape (n,) or (n, d), nm, optional
        Coordinates of the file's one model; default the initial positions (1D and 2D
        padded with zeros to 3D).
    overwrite : bool
        Replace an existing file.

    Returns
    -------
    Path

    Notes
    -----
    Load a DCD with it: ``mdtraj.load("run.dcd", top="run.cif")``; in VMD,
    ``mol new run.cif`` then ``mol addfile run.dcd``; in PyMOL, ``load run.cif`` then
    ``load_traj run.dcd``. Coordinates are in Angstrom there (the files' unit), nm here.
    """
    import openmm.app as app
    import openmm.unit as u

    from ._validate import strip_units
    from .openmm_system import openmm_topology

    path = check_output_path("path", path, overwrite=overwrite)
    if hasattr(model, "topology") and hasattr(model, "xyz"):  # a ChainSystem
        topology, xyz = model.topology, np.array(model.xyz)
    else:
        topology = openmm_topology(model.n, model.edges)
        xyz = padded_xyz(model.x0, model.n)
    if positions is not None:
        positions = np.asarray(strip_units("positions", positions, "nm"), dtype=float)
        if positions.ndim == 2 and positions.shape[0] != xyz.shape[0]:
            raise ValueError(f"positions: expected an array of shape ({xyz.shape[0]},) or "
                             f"({xyz.shape[0]}, d), found shape {positions.shape}")
        xyz = padded_xyz(positions, xyz.shape[0])
    parent = path.parent if str(path.parent) else Path(".")
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".cif", dir=parent)
    try:
        with os.fdopen(fd, "w") as fh:
            app.PDBxFile.writeFile(topology, u.Quantity(xyz, u.nanometer), fh, keepIds=True)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_topology(path):
    """The mdtraj Topology stored in an HDF5 trajectory."""
    from mdtraj.formats import HDF5TrajectoryFile

    try:
        with HDF5TrajectoryFile(os.fspath(path), mode="r") as f:
            return f.topology
    except Exception as exc:
        raise _unreadable(Path(os.fspath(path)), "HDF5", exc) from None


def plot_relaxation(times, positions, path=None, *, ax=None, masses: int = 24,
                    overwrite: bool = False, title: str | None = None):
    """Positions against time for ``masses`` evenly chosen masses.

    Parameters
    ----------
    times : array_like, shape (frames,), ps
        NaN times (DCD) are replaced by the frame index.
    positions : array_like, shape (frames, n), nm
    path : path-like, optional
        Also write the figure there (any matplotlib format; checked before drawing).
    ax : matplotlib Axes, optional
        Draw into it; default a new figure.
    masses : int
        How many masses to draw.
    overwrite : bool
        Replace an existing ``path``.
    title : str, optional

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib.pyplot as plt

    if path is not None:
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
    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 4.5))
    fig = ax.figure
    ax.plot(times, positions[:, pick], lw=0.8)
    ax.set_xlabel("time (ps; after the dynamics: Newton steps, placeholder times)")
    ax.set_ylabel("position x (nm)")
    ax.set_title(title or f"relaxation of {len(pick)} of {n} masses")
    if own:
        fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=120)
        if own:
            plt.close(fig)  # written; the pyplot window is not needed (fig stays usable)
    return fig
