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

    Where ``cli`` names one of ``train/flags.py``'s parsers, the command line is
    parsed by that parser first, which needs neither JAX nor MuJoCo: help, an
    unknown or mistyped flag and a value of the wrong type are answered (exit 0
    or 2, argparse's usual line) before they load.  The command parses it again
    with the same parser once started."""
    signal.signal(signal.SIGINT, _starting)
    if cli is not None:
        from train.flags import PARSERS

        PARSERS[cli]().parse_args(sys.argv[1:])  # help or a flag's error exits here


def restore_interrupts() -> None:
    """Ctrl-C raises ``KeyboardInterrupt`` again (in the main thread only)."""
    if threading.current_thread() is threading.main_thread():
        if signal.getsignal(signal.SIGINT) is _starting:
            signal.signal(signal.SIGINT, signal.default_int_handler)
