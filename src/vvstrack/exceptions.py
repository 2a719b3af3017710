"""Exceptions of vvstrack, all rooted at :class:`VvstrackError`.

A user's mistake (a bad file, a bad argument) raises :class:`InputError`, whose message is one line
naming the source, the field and what is wrong; the command line prints it and exits with status 2.
"""

from __future__ import annotations

from os import PathLike


class VvstrackError(Exception):
    """Base class of every error vvstrack raises on purpose."""


class InputError(VvstrackError, ValueError):
    """Bad user input: a file, a field of it, or an argument.

    Attributes:
        source: the file (or "argument") the problem is in.
        field: the field, line or key that is wrong.
        problem: what is wrong with it.
    """

    def __init__(self, source: str | PathLike[str], field: str, problem: str) -> None:
        self.source = str(source)
        self.field = field
        self.problem = problem
        super().__init__(f"{self.source}: {field}: {problem}")
