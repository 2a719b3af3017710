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


def short(value: Any, limit: int = 60) -> str:
    """``repr(value)`` cut to ``limit`` characters, for one-line messages."""
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def load_yaml_mapping(path: str | Path) -> dict[str, Any]:
    """Read a YAML file whose top level is a mapping."""
    path = Path(path)
    text = read_text_file(path)
    try:
        data = yaml.safe_load(text)
    except RecursionError:
        raise InputError(path, "YAML", "nested too deeply") from None
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f"line {mark.line + 1}" if mark is not None else "YAML"
        raise InputError(path, where, f"not valid YAML ({getattr(error, 'problem', error)})") from None
    if not isinstance(data, dict):
        raise InputError(path, "top level", "must be a mapping of fields")
    return data


def read_text_file(path: str | Path, field: str = "file") -> str:
    """The UTF-8 text of a file.

    Raises:
        InputError: the file is missing, a folder, unreadable or not UTF-8 text.
    """
    path = Path(path)
    if path.is_dir():
        raise InputError(path, field, "is a folder, not a file")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, field, "does not exist") from None
    except OSError as error:
        raise InputError(path, field, f"cannot be read ({error.strerror or error})") from None
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[: error.start].count(b"\n") + 1
        raise InputError(path, f"line {line}", f"is not UTF-8 text (byte {data[error.start]:#04x})") from None


def require(data: dict[str, Any], key: str, source: str | Path, prefix: str = "") -> Any:
    """Return ``data[key]``, or raise naming the missing field."""
    if key not in data or data[key] is None:
        raise InputError(source, prefix + key, "missing")
    return data[key]


def check_name(value: Any, source: str | Path, field: str) -> str:
    """A name: a non-empty string (or a number YAML read as one) with no surrounding space or control character."""
    if isinstance(value, bool) or not isinstance(value, (str, int)):
        raise InputError(source, field, f"expected a name, got {short(value)}")
    name = str(value)
    if not name or name != name.strip() or any(ord(c) < 32 or ord(c) == 127 for c in name):
        raise InputError(source, field, f"{name!r} is not a usable name (empty, spaces around or control characters)")
    return name


def check_number(value: Any, source: str | Path, field: str, *, positive: bool = False) -> float:
    """A finite real number (``bool`` is refused)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise InputError(source, field, f"expected a number, got {short(value)}")
    try:
        number = float(value)
    except OverflowError:
        number = math.inf
    if not math.isfinite(number):
        raise InputError(source, field, f"must be finite, got {short(value)}")
    if positive and number <= 0.0:
        raise InputError(source, field, f"must be positive, got {short(value)}")
    return number


def check_vector(value: Any, size: int, source: str | Path, field: str) -> np.ndarray:
    """A list of ``size`` finite numbers, as a float64 array of shape (size,)."""
    if not isinstance(value, (list, tuple)) or len(value) != size:
        raise InputError(source, field, f"expected a list of {size} numbers, got {short(value)}")
    return np.array([check_number(x, source, f"{field}[{i}]") for i, x in enumerate(value)])


def check_matrix(value: Any, rows: int, cols: int, source: str | Path, field: str) -> np.ndarray:
    """A nested list of shape (rows, cols) of finite numbers."""
    if not isinstance(value, (list, tuple)) or len(value) != rows:
        raise InputError(source, field, f"expected {rows} rows of {cols} numbers, got {short(value)}")
    return np.array([check_vector(row, cols, source, f"{field}[{i}]") for i, row in enumerate(value)])
