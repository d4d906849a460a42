"""Exceptions of openmm_chain.

Bad user input raises the built-in ``ValueError`` / ``TypeError`` (with a message naming
the argument, what was found and what was expected). Failures of the physics raise one
of the classes below, all derived from :class:`OpenMMChainError`, so a caller can catch
everything this package raises on purpose with one ``except``.
"""

__all__ = [
    "OpenMMChainError",
    "ConvergenceError",
    "OrderingError",
    "ResultsFileError",
    "SchedulerError",
    "TrajectoryFileError",


    "WorkerPoolError",
    "SamplingError",
    "BenchmarkError",
]


class OpenMMChainError(Exception):
    """Base class of the errors raised by openmm_chain."""


class ConvergenceError(OpenMMChainError, RuntimeError):
    """A relaxation did not reach its force tolerance (or produced NaN).

    The message says how far it got and what to try (more steps, a looser tolerance,
    another platform or precision).
    """


class OrderingError(OpenMMChainError, RuntimeError):
    """Masses passed each other, or the order guard did work at the final state."""


class ResultsFileError(OpenMMChainError):
    """A results database is corrupt, from another version, or otherwise unusable."""


class SchedulerError(OpenMMChainError, ConnectionError):
    """The Dask scheduler could not be reached, or Dask is not installed."""


class TrajectoryFileError(OpenMMChainError, ValueError):
    """A trajectory file is truncated, damaged or not a trajectory; the message names it."""


class WorkerPoolError(OpenMMChainError, RuntimeError):
    """The local worker processes of a sweep died before finishing their trials (the
    message says the likely cause: a script without a ``__main__`` guard, or memory)."""


class SamplingError(OpenMMChainError, ValueError):
    """A random generator found no valid sample (e.g. no connected network) within its
    number of tries. A ``ValueError`` too: the parameters make valid samples rare; the
    message says which to change."""


class BenchmarkError(OpenMMChainError, RuntimeError):
    """A benchmark case failed (or timed out) in its child process; the message names the
    case and quotes the child's error."""
