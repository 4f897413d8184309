"""Command-line entry points: ``python -m train.train | evaluate | sweep | compare``."""

import signal
import sys
import threading


def _starting(signum, frame):
    print("interrupted while starting: nothing was written", file=sys.stderr, flush=True)
    raise SystemExit(130)


def exit_quietly_while_starting(cli: str | None = None) -> None:
    """Ctrl-C during the seconds the imports take (JAX, MuJoCo) exits with one
    line and code 130 instead of a ``KeyboardInterrupt`` traceback; call first
    thing in a ``__main__`` module, then :func:`restore_interrupts` once started.

    Where ``cli`` names one of ``train/flags.py``'s parsers and the command line
    asks for help, the help is printed from that parser, which needs neither
    JAX nor MuJoCo, and the process exits before they load."""
    signal.signal(signal.SIGINT, _starting)
    if cli is not None and asks_for_help(sys.argv[1:]):
        from train.flags import PARSERS

        PARSERS[cli]().parse_args(sys.argv[1:])  # prints the help (or the flag's error), exits


def asks_for_help(argv: list[str]) -> bool:
    """``-h``, ``--help`` or a prefix of it (``--hel``) before any ``--``."""
    for tok in argv:
        if tok == "--":
            return False
        if tok == "-h" or (len(tok) > 3 and "--help".startswith(tok)):
            return True
    return False


def restore_interrupts() -> None:
    """Ctrl-C raises ``KeyboardInterrupt`` again (in the main thread only)."""
    if threading.current_thread() is threading.main_thread():
        if signal.getsignal(signal.SIGINT) is _starting:
            signal.signal(signal.SIGINT, signal.default_int_handler)
