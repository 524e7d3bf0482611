"""Errors that the command line turns into a one-line message and an exit code."""

from __future__ import annotations


class UserError(ValueError):
    """Bad input from the user: a one-line message naming the field; exit code 2."""


class RunFailed(RuntimeError):
    """A run that could not produce a result (diverged, solver failed); exit code 1."""
