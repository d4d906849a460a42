"""Input checks shared by the package: every message names the argument, says what was
found and what was expected (``"dmax: expected a number in (0, 1), found 1.5"``).

``name=None`` leaves the name out of the message: the command line's argument parser
names the option itself (``"argument --dmax: expected a number in (0, 1), found 1.5"``).

:data:`MODEL_INTERVALS` is the one place where the intervals of the model parameters
live; :func:`check_model` applies them wherever a parameter enters (the chain, a sweep
point, the command line, the benchmark).
"""

from __future__ import annotations

import numbers
import os
import sys
from pathlib import Path
from types import MappingProxyType

import numpy as np


def _named(name, text: str) -> str:
    return text if name is None else f"{name}: {text}"


def check_int(name: str | None, value, *, minimum: int | None = None,
              maximum: int | None = None) -> int:
    """Return ``value`` as int; TypeError for non-integers, ValueError if out of range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(_named(name, f"expected an integer, found {type(value).__name__} "
                                     f"{value!r}"))
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(_named(name, f"expected an integer >= {minimum}, found {value}"))
    if maximum is not None and value > maximum:
        raise ValueError(_named(name, f"expected an integer <= {maximum}, found {value}"))
    return value


def check_float(
    name: str | None,
    value,
    *,
    low: float | None = None,
    high: float | None = None,
    low_open: bool = False,
    high_open: bool = False,
) -> float:
    """Return ``value`` as a finite float inside the stated interval.

    ``low_open``/``high_open`` exclude the end points. TypeError for non-numbers,
    ValueError for NaN, infinities and values outside the interval.
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(_named(name, f"expected a real number, found {type(value).__name__} "
                                     f"{value!r}"))
    value = float(value)
    interval = _interval(low, high, low_open, high_open)
    if not np.isfinite(value):
        raise ValueError(_named(name, f"expected a finite number in {interval}, found {value}"))
    bad_low = low is not None and (value <= low if low_open else value < low)
    bad_high = high is not None and (value >= high if high_open else value > high)
    if bad_low or bad_high:
        raise ValueError(_named(name, f"expected a number in {interval}, found {value}"))
    return value


def _interval(low, high, low_open, high_open) -> str:
    left = "(" if (low_open or low is None) else "["
    right = ")" if (high_open or high is None) else "]"
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    return f"{left}{lo}, {hi}{right}"


def check_choice(name: str | None, value, choices) -> str:
    """Return ``value`` if it is one of ``choices`` (case-sensitive), else ValueError."""
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise ValueError(_named(name, f"expected one of {listed}, found {value!r}"))
    return value


#: Intervals of the model parameters, ``name -> (low, high, low_open, high_open)``
#: (None: unbounded). dmax < 1 keeps every rest length positive; eps = 0 (no repulsion)
#: is a valid model; gamma, the cutoff, the truncnorm width and a force tolerance
#: (kJ/mol/nm) must be positive.
MODEL_INTERVALS = MappingProxyType({
    "dmax": (0.0, 1.0, True, True),
    "gamma": (0.0, None, True, False),
    "eps": (0.0, None, False, False),
    "cutoff": (0.0, None, True, False),
    "sigma": (0.0, None, True, False),
    "tolerance": (0.0, None, True, False),
})


def check_model(parameter: str, value, *, name: str | None = "") -> float:
    """Check a model parameter (a key of :data:`MODEL_INTERVALS`) against its interval.

    ``name`` is the name used in the message (default: ``parameter`` itself; None: no
    name, for the argument parser)."""
    low, high, low_open, high_open = MODEL_INTERVALS[parameter]
    return check_float(parameter if name == "" else name, value, low=low, high=high,
                       low_open=low_open, high_open=high_open)


def check_array(name: str, value, *, shape: tuple, dtype=float) -> np.ndarray:
    """Return ``value`` as a finite array of ``shape`` (``None`` entries match any size)."""
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        expected = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected an array of shape {expected}, found shape {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, found NaN or infinity")
    return arr


def _blocking_file(folder: Path):
    """The first existing path on the way up from ``folder`` if it is not a folder."""
    probe = folder
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    return None if (not probe.exists() or probe.is_dir()) else probe


def check_output_path(name: str | None, path, *, overwrite: bool = False,
                      suffixes=None) -> Path:
    """Check that a file can be written at ``path`` before any work starts.

    Refused (ValueError, naming ``name``): a folder that does not exist or is a file, a
    folder this process may not write in, ``path`` itself a folder, an existing file
    without ``overwrite`` (or one that may not be written), a name not ending in one of
    ``suffixes`` (case-insensitive, e.g. ``(".png", ".pdf")``). Nothing is created.
    """
    path = Path(os.fspath(path))
    shown = str(path)
    parent = path.parent if str(path.parent) else Path(".")
    if suffixes is not None and path.suffix.lower() not in suffixes:
        raise ValueError(_named(name, f"expected a file ending in one of "
                                      f"{', '.join(suffixes)}, found {shown!r}"))
    if not parent.is_dir():
        blocking = _blocking_file(parent)
        why = (f"{str(blocking)!r} is a file, not a folder" if blocking is not None
               else f"folder {str(parent)!r} does not exist")
        raise ValueError(_named(name, f"expected a path in an existing folder, found "
                                      f"{shown!r} ({why})"))
    if path.is_dir():
        raise ValueError(_named(name, f"expected a file path, found the folder {shown!r}"))
    if path.exists() and not overwrite:
        raise ValueError(_named(name, f"{shown!r} exists; expected a new file "
                                      "(pass overwrite=True / --overwrite to replace it)"))
    if path.exists() and not os.access(path, os.W_OK):
        raise ValueError(_named(name, f"expected a file that can be replaced, found "
                                      f"{shown!r} read-only"))
    if not os.access(parent, os.W_OK | os.X_OK):
        raise ValueError(_named(name, f"expected a folder that can be written, found "
                                      f"{str(parent)!r} read-only (for {shown!r})"))
    return path


def check_output_folder(name: str | None, path) -> Path:
    """Check that ``path`` is a folder that exists and can be written, or can be created
    with its missing parents (the first existing one up the way must be a writable
    folder). Nothing is created."""
    path = Path(os.fspath(path))
    blocking = _blocking_file(path)
    if blocking is not None:
        found = (f"the file {str(path)!r}" if blocking == path
                 else f"{str(path)!r}, inside the file {str(blocking)!r}")
        raise ValueError(_named(name, f"expected a folder (existing or new), found {found}"))
    probe = path
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if not os.access(probe, os.W_OK | os.X_OK):
        raise ValueError(_named(name, f"expected a folder that can be written or created, "
                                      f"found {str(probe)!r} read-only (for {str(path)!r})"))
    return path


#: Units of the package's unit system (OpenMM's), by the name the docstrings use.
_UNITS = {
    "nm": lambda u: u.nanometer,
    "ps": lambda u: u.picosecond,
    "1/ps": lambda u: u.picosecond ** -1,
    "amu": lambda u: u.dalton,
    "kJ/mol": lambda u: u.kilojoule_per_mole,
    "kJ/mol/nm": lambda u: u.kilojoule_per_mole / u.nanometer,
    "kJ/mol/nm^2": lambda u: u.kilojoule_per_mole / u.nanometer ** 2,
    "kJ/mol nm^2": lambda u: u.kilojoule_per_mole * u.nanometer ** 2,
}


def strip_units(name: str, value, unit: str):
    """``value`` as a plain number (or array) in ``unit``, the package's unit of ``name``.

    An ``openmm.unit.Quantity`` is converted (``1.0*kilocalorie_per_mole/angstrom`` for a
    kJ/mol/nm argument gives 41.84); anything else is returned unchanged, a plain number
    being taken to be in ``unit`` already. This is the one place units are stripped, at
    the door of the public functions, as ``openmm.app`` does; inside, the package works
    in plain floats of OpenMM's unit system (nm, ps, kJ/mol, amu).

    Raises
    ------
    TypeError
        A Quantity whose unit cannot be converted to ``unit``.

    Examples
    --------
    >>> import openmm.unit as u
    >>> strip_units("gamma", 1.0 * u.kilojoule_per_mole / u.nanometer, "kJ/mol/nm")
    1.0
    >>> round(strip_units("cutoff", 5.0 * u.angstrom, "nm"), 12)
    0.5
    >>> strip_units("gamma", 2.0, "kJ/mol/nm")
    2.0
    """
    quantity = sys.modules.get("openmm.unit.quantity")  # no Quantity exists without it
    if quantity is None or not isinstance(value, quantity.Quantity):
        return value
    target = _UNITS[unit](sys.modules["openmm.unit"])
    if not value.unit.is_compatible(target):
        raise TypeError(f"{name}: expected a quantity in {unit} (or a plain number in "
                        f"{unit}), found one in {value.unit.get_symbol()}")
    return value.value_in_unit(target)
