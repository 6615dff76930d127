"""The error boundary of the ``tirl`` command: every failure ends as one printable line on stderr
and a non-zero exit (``--debug`` adds the traceback)."""

from __future__ import annotations

import argparse
import sys
import traceback


EXIT_USAGE = 2
ERROR_CAP = 500     # characters of an error line


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage dump
        raise CliError(message)


def one_line(message: object) -> str:
    """An error message on one printable line of at most ERROR_CAP characters."""
    text = " ".join(str(message).split())
    text = "".join(ch if ch.isprintable() else "?" for ch in text[:ERROR_CAP + 1])
    return text if len(text) <= ERROR_CAP else text[:ERROR_CAP - 3] + "..."


def _fail(message: str, code: int, debug: bool) -> int:
    if debug:
        traceback.print_exc()
    print(f"tirl: error: {message}", file=sys.stderr)
    return code
