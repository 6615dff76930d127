"""The error boundary of the ``tirl`` command: every failure ends as one printable line on stderr
(``tirl_core.spec.text.one_line``) and a non-zero exit (``--debug`` adds the traceback)."""

from __future__ import annotations

import argparse
import sys
import traceback


EXIT_USAGE = 2


class CliError(Exception):
    """A user-facing failure: printed as one line, exit status 2."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, not argparse's usage dump
        raise CliError(message)


def _fail(message: str, code: int, debug: bool) -> int:
    if debug:
        traceback.print_exc()
    print(f"tirl: error: {message}", file=sys.stderr)
    return code
