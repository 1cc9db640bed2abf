"""Crash-safe file output: nothing half-written survives an interruption."""

import os


def atomic_write(path, write):
    """Calls ``write(f)`` on a temporary binary file, fsyncs it, then renames it onto ``path``.

    A reader (or a resumed run) sees either the old file or the complete new one.
    """
    tmp = f"{path}.{os.getpid()}.tmp"
    with open(tmp, "wb") as f:
        write(f)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
