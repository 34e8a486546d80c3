"""Helpers shared by the entry points: one-line errors, cell parsing."""
import os
import sys
from pathlib import Path


class UsageError(ValueError):
    """A user mistake on the command line; printed as one line, exit code 2."""


def parse_cell(text: str, name: str) -> tuple:
    """Parse "row,col" into a pair of ints or raise UsageError naming the flag."""
    parts = text.replace(" ", "").split(",")
    if len(parts) != 2:
        raise UsageError(f"{name}: expected ROW,COL, got {text!r}")
    try:
        return int(parts[0]), int(parts[1])
    except ValueError:
        raise UsageError(f"{name}: coordinates must be integers, got {text!r}") from None


def absolute(path):
    """``path`` made absolute against the folder the user typed it in (None stays None).

    Paths are resolved once, where they enter (CLI parsing, environment variables), so nothing
    that later changes folder or starts a subprocess reads a relative path against another folder.
    """
    if path is None or str(path) == "":
        return None
    return str(Path(os.path.expanduser(str(path))).absolute())


def parse_list(text: str, allowed, name: str) -> list:
    """Parse "a,b" into a list, each item in ``allowed``, or raise UsageError."""
    items = [x for x in text.replace(" ", "").split(",") if x]
    if not items:
        raise UsageError(f"{name}: empty list")
    for x in items:
        if x not in allowed:
            raise UsageError(f"{name}: unknown value {x!r}; choose from {', '.join(allowed)}")
    return items


def run_cli(main, prog: str, argv=None) -> int:
    """Run ``main(argv)``; turn ValueError (bad input) into a one-line error and exit code 2."""
    try:
        return int(main(argv) or 0)
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130
