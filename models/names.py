"""What the name of a registry entry may be (controllers, roads, scenarios, tuning costs).

A name is typed on the command line (``--controller NAME``, comma-separated lists), is the
folder of a comparison's time series (``<controller>/timeseries.parquet``), a table of a
gains file (``[<controller>.gains]``) and a column value of every result table, so it must
survive all of them: letters, digits, ``-`` and ``_``, starting with a letter or digit, at
most :data:`MAX_LENGTH` characters, and not equal (ignoring case, as file systems may) to a
name already taken.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

#: Longest name of a registry entry.
MAX_LENGTH = 40
_NAME = re.compile(rf"[A-Za-z0-9][A-Za-z0-9_-]{{0,{MAX_LENGTH - 1}}}")


def name_problem(
    name: object, taken: Iterable[str], what: str, reserved: Iterable[str] = ()
) -> str:
    """Why ``name`` cannot name a new ``what`` (a one-line message starting ``name:``), or ''.

    Parameters
    ----------
    name : object
        The proposed name.
    taken : iterable of str
        Names already registered.
    what : str
        The kind of entry (``controller``, ``road``, ...), for the message.
    reserved : iterable of str
        Words the command line gives another meaning (``all`` for controllers).
    """
    if not isinstance(name, str) or not name:
        return f"name: must be a non-empty string, got {name!r}"
    if not _NAME.fullmatch(name):
        return (
            f"name: {name!r} cannot name a {what}: use letters, digits, '-' and '_' (starting "
            f"with a letter or digit, at most {MAX_LENGTH} characters); it is typed on the "
            "command line and used as a folder and table name"
        )
    if name in set(reserved):
        return f"name: {name!r} is a reserved word of the command line; choose another name"
    for other in taken:
        if other == name:
            return f"name: {what} {name!r} is already registered"
        if other.lower() == name.lower():
            return (
                f"name: {name!r} differs from the registered {what} {other!r} only in case "
                "(their folders would be the same on many file systems)"
            )
    return ""
