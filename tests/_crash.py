"""Fault injection for kill tests: runs the `afxntsm` CLI and SIGKILLs itself at a chosen file write.

    python tests/_crash.py PATTERN K PHASE afxntsm-args...

The K-th `atomic_write` (1-based, counted in this process) of a file whose name matches the regular
expression PATTERN is interrupted by SIGKILL: ``before`` it starts, ``during`` it (half the bytes
written to the temporary file, flushed to disk) or ``after`` the file is in place. Every module of
the package writes through `afxntsm_jax._io.atomic_write`, which is what is wrapped here.
"""

import io
import os
import re
import signal
import sys


def main():
    pattern, k, phase, argv = re.compile(sys.argv[1]), int(sys.argv[2]), sys.argv[3], sys.argv[4:]
    from afxntsm_jax import _io, cli

    original, count = _io.atomic_write, [0]

    def die():
        os.kill(os.getpid(), signal.SIGKILL)

    def atomic_write(path, write):
        if not pattern.search(os.path.basename(str(path))):
            return original(path, write)
        count[0] += 1
        if count[0] != k:
            return original(path, write)
        if phase == "before":
            die()
        if phase == "during":
            buf = io.BytesIO()
            write(buf)
            data = buf.getvalue()

            def half(f):
                f.write(data[: len(data) // 2])
                f.flush()
                os.fsync(f.fileno())
                die()

            return original(path, half)
        original(path, write)
        die()

    _io.atomic_write = atomic_write
    sys.argv = ["afxntsm", *argv]
    sys.exit(cli.run())


if __name__ == "__main__":
    main()
