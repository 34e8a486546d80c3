"""Helpers shared by the entry points: one-line errors, cell parsing, and rerun's command-line
flags (a recording is started from them here; ``tkheur.core.recording`` logs to it)."""

import argparse
import os
import sys
from typing import NamedTuple, Optional

from tkheur.core.errors import FieldError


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


def parse_list(text: str, allowed, name: str) -> list:
    """Parse "a,b" into a list, each item in ``allowed``, or raise UsageError."""
    items = [x for x in text.replace(" ", "").split(",") if x]
    if not items:
        raise UsageError(f"{name}: empty list")
    for x in items:
        if x not in allowed:
            raise UsageError(f"{name}: unknown value {x!r}; choose from {', '.join(allowed)}")
    return items


FLAGS = {"backend": "--cnn-backend"}
"""Fields whose flag is not ``--field-name`` (the library's errors name fields; these commands name flags)."""


def field_docs(cls) -> dict:
    """Field docstrings of a config dataclass ``cls`` (the string literal under each field), with
    ``%`` escaped for argparse's help formatting ("1% of lr" would otherwise read as a format)."""
    import ast
    import inspect

    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body
    docs = {}
    for a, b in zip(body, body[1:]):
        if (
            isinstance(a, ast.AnnAssign)
            and isinstance(b, ast.Expr)
            and isinstance(getattr(b, "value", None), ast.Constant)
        ):
            docs[a.target.id] = " ".join(str(b.value.value).split()).replace("%", "%%")
    return docs


def run_cli(main, prog: str, argv=None) -> int:
    """Run ``main(argv)``; turn bad input (ValueError) into a one-line error and exit code 2.

    A :class:`tkheur.core.errors.FieldError` names a field; it is printed with its flag instead."""
    try:
        return int(main(argv) or 0)
    except FieldError as e:
        print(f"{prog}: error: {e.as_flags(FLAGS)}", file=sys.stderr)
        return 2
    except ValueError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{prog}: interrupted", file=sys.stderr)
        return 130


def show_progress(quiet: bool = False) -> None:
    """Print the library's progress (the ``tkheur`` logger) on stderr, one line each, unless ``quiet``."""
    import logging

    log = logging.getLogger("tkheur")
    if quiet or any(getattr(h, "_tkheur_cli", False) for h in log.handlers):
        return
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(message)s"))
    handler._tkheur_cli = True
    log.addHandler(handler)
    log.setLevel(logging.INFO)


def add_args(parser: argparse.ArgumentParser) -> None:
    """rerun's own flags (--headless, --connect, --serve, --save, ...)."""
    import rerun as rr

    rr.script_add_args(parser)


def wants_recording(args) -> bool:
    """True if the user passed one of rerun's output flags."""
    return bool(
        getattr(args, "save", None)
        or getattr(args, "connect", False)
        or getattr(args, "serve", False)
        or getattr(args, "stdout", False)
        or getattr(args, "headless", False)
    )


class Recording(NamedTuple):
    """A started recording: the ``rerun`` module to log with, and the rerun options it runs under."""

    rr: object
    options: argparse.Namespace

    @property
    def save(self):
        """The file it is saved to, or None."""
        return getattr(self.options, "save", None)


def setup(args, application_id: str, default_save=None, blueprint=None) -> Optional[Recording]:
    """Start the recording for the rerun flags in ``args`` (read, never changed); with none of them,
    save to ``default_save`` if given. Returns a :class:`Recording`, or None when recording is off
    (``RERUN=off``, or no flag and no default)."""
    import rerun as rr

    if os.environ.get("RERUN", "").lower() in ("off", "0", "false", "no"):
        return None
    options = argparse.Namespace(**vars(args))  # a copy: the caller's arguments stay as parsed
    if not wants_recording(options):
        if default_save is None:
            return None
        options.save = str(default_save)
    rr.script_setup(options, application_id, default_blueprint=blueprint)
    from tkheur.core.recording import log_annotation

    log_annotation(rr)
    return Recording(rr, options)


def teardown(recording: Optional[Recording]) -> None:
    """Flush and close a recording from :func:`setup` (None: nothing to do)."""
    if recording is not None:
        recording.rr.script_teardown(recording.options)
