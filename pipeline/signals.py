"""Signals during a command: SIGINT (Ctrl-C), SIGTERM (``timeout``, ``kill``) and SIGHUP (a closed
terminal) all end it the same way: an ``Interrupted`` exception unwinds the stack, so a bake
removes its temporary folder and publishes nothing, and the CLI exits with 128 + the signal
number (130, 143, 129) after one line on stderr.

An interrupt is never lost: a library can catch the exception (USD's plugin loading once
swallowed a KeyboardInterrupt raised inside it), so the signal is also remembered and
``check()`` raises it again; the bake calls ``check()`` before every stage and before it
publishes. Once one signal arrived, later ones are only remembered (the clean-up that is running
is not interrupted half-way).
"""
from __future__ import annotations

import contextlib
import signal
import threading
from typing import Iterator

SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

_received: list[int] = []


class Interrupted(KeyboardInterrupt):
    """A signal ended the work; ``exit_code`` = 128 + the signal number."""

    def __init__(self, signum: int):
        self.signum = signum
        self.exit_code = 128 + signum
        super().__init__(signal.Signals(signum).name)


def _handler(signum, frame) -> None:
    first = not _received
    _received.append(signum)
    if first:
        raise Interrupted(signum)


def install() -> None:
    """Route SIGINT, SIGTERM and SIGHUP to ``Interrupted`` (main thread only; elsewhere a no-op)."""
    if threading.current_thread() is not threading.main_thread():
        return
    _received.clear()
    for s in SIGNALS:
        signal.signal(s, _handler)


@contextlib.contextmanager
def installed() -> Iterator[None]:
    """``install()`` for the duration of a block, restoring the previous handlers after."""
    previous = {s: signal.getsignal(s) for s in SIGNALS}
    install()
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
        _received.clear()


def check() -> None:
    """Raise ``Interrupted`` if a signal arrived since ``install()`` (even one whose exception a
    library swallowed)."""
    if _received:
        raise Interrupted(_received[0])
