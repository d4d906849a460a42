"""Input checks shared by the package: every message names the argument, says what was
found and what was expected (``"dmax: expected a float in (0, 1), found 1.5"``)."""

from __future__ import annotations

import numbers
import os
import sys
from pathlib import Path

import numpy as np


def check_int(name: str, value, *, minimum: int | None = None, maximum: int | None = None) -> int:
    """Return ``value`` as int; TypeError for non-integers, ValueError if out of range."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name}: expected an integer, found {type(value).__name__} {value!r}")
    value = int(value)
    if minimum is not None and value < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, found {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name}: expected an integer <= {maximum}, found {value}")
    return value


def check_float(
    name: str,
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
        raise TypeError(f"{name}: expected a real number, found {type(value).__name__} {value!r}")
    value = float(value)
    interval = _interval(low, high, low_open, high_open)
    if not np.isfinite(value):
        raise ValueError(f"{name}: expected a finite number in {interval}, found {value}")
    bad_low = low is not None and (value <= low if low_open else value < low)
    bad_high = high is not None and (value >= high if high_open else value > high)
    if bad_low or bad_high:
        raise ValueError(f"{name}: expected a number in {interval}, found {value}")
    return value


def _interval(low, high, low_open, high_open) -> str:
    left = "(" if (low_open or low is None) else "["
    right = ")" if (high_open or high is None) else "]"
    lo = "-inf" if low is None else f"{low:g}"
    hi = "inf" if high is None else f"{high:g}"
    return f"{left}{lo}, {hi}{right}"


def check_choice(name: str, value, choices) -> str:
    """Return ``value`` if it is one of ``choices`` (case-sensitive), else ValueError."""
    if value not in choices:
        listed = ", ".join(repr(c) for c in choices)
        raise ValueError(f"{name}: expected one of {listed}, found {value!r}")
    return value


def check_array(name: str, value, *, shape: tuple, dtype=float) -> np.ndarray:
    """Return ``value`` as a finite array of ``shape`` (``None`` entries match any size)."""
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        expected = "(" + ", ".join("any" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected an array of shape {expected}, found shape {arr.shape}")
    if arr.dtype.kind == "f" and not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, found NaN or infinity")
    return arr


def check_output_path(name: str, path, *, overwrite: bool = False) -> Path:
    """Check that ``path`` can be written: its folder exists, and it does not exist unless
    ``overwrite``. Called before any work starts, so nothing is half-written on error."""
    path = Path(os.fspath(path))
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise ValueError(f"{name}: expected a path in an existing folder, found {str(path)!r} "
                         f"(folder {str(parent)!r} does not exist)")
    if path.exists() and not overwrite:
        raise ValueError(f"{name}: {str(path)!r} exists; expected a new file "
                         "(pass overwrite=True / --overwrite to replace it)")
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
