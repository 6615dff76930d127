"""The one error type of tirl_logging."""


class StoreError(Exception):
    """A store path, run or file cannot be read or written; the message is one line."""
