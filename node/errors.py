"""Errors a person can act on (the CLI prints them as one line and exits 2)."""


class BusError(RuntimeError):
    """The Zenoh session could not be opened; the message says why and what to do."""


def os_error_line(e: OSError) -> str:
    """An OSError as the one line the commands print: ``error: PATH: reason``."""
    return f"error: {f'{e.filename}: ' if e.filename is not None else ''}{e.strerror or e}"
