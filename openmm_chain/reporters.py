"""Reporters: what a relaxation shows and writes while it runs, composed like openmm.app's.

Contract: :func:`openmm_chain.relax.relax` takes ``reporters=(...)``, as an OpenMM
``Simulation`` takes ``simulation.reporters.append(...)``; the engines call each
reporter's hooks and nothing else reaches the user through the state's ``info``:

* :meth:`Reporter.start` ``(chain)`` once, before any work;
* :meth:`Reporter.report` ``(frame)`` for each :class:`Frame` of the relaxation: the
  start (``t = 0``), the damped dynamics every ``report_interval`` steps, each step of
  the Newton stage, and the final state (2D/3D: the start, the minimiser's positions
  and each iteration of the certified L-BFGS/Newton minimisation, stage "minimize");
* :meth:`Reporter.progress` ``(stage, done, total, text)`` as the work advances;
* :meth:`Reporter.finish` ``(state)`` with the checked :class:`~openmm_chain.state.RelaxedState`,
  or :meth:`Reporter.abort` if the relaxation raised.

Frame times (ps) are those of the dynamics; the frames after it (the Newton path to the
equilibrium and the final state) get placeholder times, one report interval apart, that
keep the times increasing: they are not times the dynamics reached (``Frame.stage``
says which is which).

Reporters given: :class:`TrajectoryReporter` (HDF5/DCD through mdtraj),
:class:`FrameReporter` (frames in memory, for a figure), :class:`ProgressReporter`
(a tqdm bar on a terminal, a log line every few seconds elsewhere). A reporter whose
``wants_frames`` is True makes the OpenMM engine run its damped dynamics by default
(frames should show the paper's dynamics, not only the minimiser).
"""

from __future__ import annotations

import sys
import time as _time
from dataclasses import dataclass

import numpy as np

__all__ = ["Frame", "Reporter", "TrajectoryReporter", "FrameReporter", "ProgressReporter",
           "STAGES"]

#: Stages a frame can come from.
STAGES = ("start", "dynamics", "newton", "minimize", "final")


@dataclass(frozen=True, eq=False)
class Frame:
    """One frame of a relaxation.

    Attributes
    ----------
    stage : str
        One of :data:`STAGES`.
    time : float, ps
        Time of the dynamics (a placeholder after the dynamics, see the module notes).
    x : ndarray, shape (n,), nm
        Positions (a copy the reporter may keep).
    """

    stage: str
    time: float
    x: np.ndarray


class Reporter:
    """Base class of the reporters: every hook does nothing; override the ones needed."""

    #: True: frames are wanted, so the OpenMM engine runs its dynamics by default.
    wants_frames = False

    def start(self, chain) -> None:
        """Called once before the relaxation starts."""

    def report(self, frame: Frame) -> None:
        """Called for each frame."""

    def progress(self, stage: str, done: int, total: int | None, text: str = "") -> None:
        """Called as the work of ``stage`` advances (``total`` None: not known)."""

    def finish(self, state) -> None:
        """Called with the checked RelaxedState."""

    def abort(self) -> None:
        """Called instead of :meth:`finish` when the relaxation raised."""


class TrajectoryReporter(Reporter):
    """Write every frame to a trajectory file (HDF5 ``.h5``/``.hdf5`` or ``.dcd``).

    The path is checked here, before any work (extension, folder, existing file without
    ``overwrite``: ValueError); frames go to a temporary file that replaces ``path`` only
    when the relaxation finishes (:class:`~openmm_chain.trajectory.TrajectoryWriter`).

    Examples
    --------
    >>> import openmm_chain as oc
    >>> TrajectoryReporter("relax.xyz")
    Traceback (most recent call last):
    ...
    ValueError: trajectory extension: expected one of '.h5', '.hdf5', '.dcd', found '.xyz'
    """

    wants_frames = True

    def __init__(self, path, *, overwrite: bool = False):
        from pathlib import Path

        from ._validate import check_choice, check_output_path
        from .trajectory import FORMATS

        check_choice("trajectory extension", Path(path).suffix.lower(), tuple(FORMATS))
        self.path = check_output_path("trajectory", path, overwrite=overwrite)
        self.overwrite = overwrite
        self._writer = None
        self.frames = 0

    def start(self, chain) -> None:
        from .trajectory import TrajectoryWriter

        self._writer = TrajectoryWriter(self.path, chain, overwrite=self.overwrite)

    def report(self, frame: Frame) -> None:
        if self._writer is not None and np.all(np.isfinite(frame.x)):
            self._writer.write(frame.x, frame.time)
            self.frames += 1

    def finish(self, state) -> None:
        if self._writer is not None:
            self._writer.close()
            self._writer = None

    def abort(self) -> None:
        if self._writer is not None:
            self._writer.abort()
            self._writer = None


class FrameReporter(Reporter):
    """Keep the frames in memory: :attr:`times` (frames,) ps, :attr:`positions`
    (frames, n) nm and :attr:`stages` (frames,) after the relaxation."""

    wants_frames = True

    def __init__(self):
        self._frames = []

    def start(self, chain) -> None:
        self._frames = []

    def report(self, frame: Frame) -> None:
        if np.all(np.isfinite(frame.x)):
            self._frames.append(frame)

    @property
    def times(self) -> np.ndarray:
        return np.array([f.time for f in self._frames], dtype=float)

    @property
    def positions(self) -> np.ndarray:
        if not self._frames:
            return np.empty((0, 0))
        return np.array([f.x for f in self._frames], dtype=float)

    @property
    def stages(self) -> tuple:
        return tuple(f.stage for f in self._frames)


class ProgressReporter(Reporter):
    """Show progress: a tqdm bar on a terminal, else a log line to ``file`` at most every
    ``interval`` seconds (and at each change of stage), so a run in a batch job or behind
    a pipe also says how far it is.

    Parameters
    ----------
    file : file object, optional
        Default ``sys.stderr``.
    interval : float, s
        Least time between log lines (not on a terminal).
    bar : bool, optional
        Force the bar (True) or the log lines (False); default: bar when ``file`` is a
        terminal.
    """

    def __init__(self, file=None, *, interval: float = 10.0, bar: bool | None = None):
        self.file = sys.stderr if file is None else file
        self.interval = float(interval)
        isatty = getattr(self.file, "isatty", lambda: False)()
        self.use_bar = isatty if bar is None else bool(bar)
        self._bar = None
        self._stage = None
        self._last = -float("inf")
        self._t0 = _time.monotonic()

    def start(self, chain) -> None:
        self._t0 = _time.monotonic()
        self._stage = None

    def progress(self, stage: str, done: int, total: int | None, text: str = "") -> None:
        if self.use_bar:
            from tqdm import tqdm

            if stage != self._stage:
                if self._bar is not None:
                    self._bar.close()
                self._bar = tqdm(total=total, desc=stage, file=self.file, leave=False,
                                 mininterval=0.5)
            self._bar.n = done
            if text:
                self._bar.set_postfix_str(text, refresh=False)
            self._bar.refresh()
        else:
            now = _time.monotonic()
            if stage != self._stage or now - self._last >= self.interval:
                of = f"/{total}" if total is not None else ""
                extra = f", {text}" if text else ""
                print(f"relax: {stage} {done}{of}{extra} ({now - self._t0:.1f} s)",
                      file=self.file, flush=True)
                self._last = now
        self._stage = stage

    def _close(self):
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def finish(self, state) -> None:
        self._close()
        if not self.use_bar:
            verdict = "converged" if state.converged else f"not converged: {state.failure}"
            print(f"relax: done in {state.wall_time:.1f} s, {verdict}", file=self.file,
                  flush=True)

    def abort(self) -> None:
        self._close()


def emit(reporters, hook: str, *args) -> None:
    """Call ``hook(*args)`` on every reporter (the engines' one way to reach them)."""
    for reporter in reporters:
        getattr(reporter, hook)(*args)
