"""The `afxntsm` console script: one subcommand per module in `afxntsm_jax.commands`.

Bad input gives a one-line error naming the value and exit code 2, never a
traceback; `--json` prints exactly one JSON object on stdout; progress goes to
stderr.
"""

import argparse
import contextlib
import importlib
import io
import os
import sys
import warnings

from ._fast import CODEGEN_FLAGS, configure_xla_cpu, duplicate_fusions_for  # noqa: F401  (re-exported: benchmarks, tests)

#: Subcommand name → module in afxntsm_jax.commands exposing add_parser(sub) and run(args).
COMMANDS = {
    "simulate": "simulate",
    "montecarlo": "montecarlo",
    "paper": "paper",
    "bounds": "bounds",
    "settling": "settling",
    "tune": "tune",
    "study": "study",
}


class _Parser(argparse.ArgumentParser):
    def error(self, message):
        """One line naming the flag and the value (argparse would print the whole usage first)."""
        self.exit(2, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="afxntsm", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, module in COMMANDS.items():
        importlib.import_module(f"afxntsm_jax.commands.{module}").add_parser(sub)
    return parser


def duplicate_fusions(argv) -> bool | None:
    """XLA's fusion mode for the command ``argv``: `duplicate_fusions_for` its problem's arm and
    actuation, read before JAX starts (the actuation study sweeps digital control); None
    (`configure_xla_cpu`'s default) where AFXNTSM_DUPLICATE_FUSIONS is set or the flags do not parse
    (`main` then reports them)."""
    from .commands._common import problem_shape

    if os.environ.get("AFXNTSM_DUPLICATE_FUSIONS") is not None:
        return None
    try:
        args = build_parser().parse_args(argv)
    except SystemExit:
        return None
    model, digital = problem_shape(args)
    return duplicate_fusions_for(model, digital or args.command == "study")


def run() -> int:
    """The console script: `configure_xla_cpu` for the command's arm (its warnings as one line each),
    then `main`."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with contextlib.redirect_stderr(io.StringIO()), contextlib.redirect_stdout(io.StringIO()):
            dup = duplicate_fusions(sys.argv[1:])  # (main prints any usage or error)
        configure_xla_cpu(duplicate_fusions=dup)
    for w in caught:
        print(f"afxntsm: warning: {w.message}", file=sys.stderr)
    return main()


def _os_error(err: OSError) -> str:
    """'Permission denied: /etc/x' rather than '[Errno 13] Permission denied: ...'."""
    where = " -> ".join(str(f) for f in (err.filename, err.filename2) if f is not None)
    what = err.strerror or str(err)
    return f"{what}: {where}" if where else what


def main(argv=None) -> int:
    """Runs one subcommand. Exit codes: 0 done; 1 a simulation failed (its status is reported);
    2 bad input or an unusable file or folder (one line naming it); 3 an internal error (one line;
    AFXNTSM_DEBUG=1 shows the traceback); 130 interrupted."""
    import jax

    jax.config.update("jax_enable_x64", True)
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # bad flags (one line, code 2) or --help (0)
        return int(exc.code or 0)
    fail = lambda msg, code=2: print(f"afxntsm {args.command}: error: {msg}", file=sys.stderr) or code  # noqa: E731
    try:
        return int(args.run(args) or 0)
    except BrokenPipeError:
        return 1
    except (ValueError, OverflowError) as err:
        return fail(err)
    except OSError as err:
        return fail(_os_error(err))
    except MemoryError:
        return fail("out of memory; use a shorter horizon, a larger step or smaller chunks")
    except KeyboardInterrupt:
        print(f"afxntsm {args.command}: interrupted", file=sys.stderr)
        return 130
    except Exception as err:  # noqa: BLE001  (a bug: still one line, never a traceback, unless debugging)
        if os.environ.get("AFXNTSM_DEBUG"):
            raise
        first = str(err).strip().splitlines()[0] if str(err).strip() else ""
        return fail(f"internal error ({type(err).__name__}: {first}); please report it, and rerun with "
                    f"AFXNTSM_DEBUG=1 for the traceback", 3)


if __name__ == "__main__":
    sys.exit(run())
