"""Validation of fields read from user files.

Each check returns clean float64 data or raises :class:`~vvstrack.exceptions.InputError` naming the file
and the field.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from .exceptions import InputError


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """Read a YAML file whose top level is a mapping."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise InputError(path, "file", "does not exist") from None
    except (OSError, UnicodeDecodeError) as error:
        raise InputError(path, "file", f"cannot be read ({error})") from None
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "YAML"
        raise InputError(path, where, f"not valid YAML ({getattr(error, 'problem', error)})") from None
    if not isinstance(data, dict):
        raise InputError(path, "top level", "must be a mapping of fields")
    return data


def require(data: dict[str, Any], key: str, source: str | Path, prefix: str = "") -> Any:
    """Return ``data[key]``, or raise naming the missing field."""
    if key not in data or data[key] is None:
        raise InputError(source, prefix + key, "missing")
    return data[key]


def check_number(value: Any, source: str | Path, field: str, *, positive: bool = False) -> float:
    """A finite real number (``bool`` is refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(source, field, f"expected a number, got {value!r}")
    number = float(value)
    if not math.isfinite(number):
        raise InputError(source, field, f"must be finite, got {value!r}")
    if positive and number <= 0.0:
        raise InputError(source, field, f"must be positive, got {value!r}")
    return number


def check_vector(value: Any, size: int, source: str | Path, field: str) -> np.ndarray:
    """A list of ``size`` finite numbers, as a float64 array of shape (size,)."""
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise InputError(source, field, f"expected a list of {size} numbers, got {value!r}")
    return np.array([check_number(x, source, f"{field}[{i}]") for i, x in enumerate(value)])


def check_matrix(value: Any, rows: int, cols: int, source: str | Path, field: str) -> np.ndarray:
    """A nested list of shape (rows, cols) of finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != rows:
        raise InputError(source, field, f"expected {rows} rows of {cols} numbers, got {value!r}")
    return np.array([check_vector(row, cols, source, f"{field}[{i}]") for i, row in enumerate(value)])
