"""A stop request by SIGTERM: a run that receives it finishes its current step, writes
a checkpoint on every rank together and exits (``parsph.cli.EXIT_INTERRUPTED``).

``mpiexec`` (MPICH's hydra) forwards a SIGTERM it receives to every rank, but each rank
may get it at another moment, in another phase of the step, so the handler only sets a
flag; the step's health collective (:class:`parsph.health.HealthCheck`) combines the
flags of all ranks, and all ranks stop after the same step.
"""
from __future__ import annotations

import signal
import threading


class StopRequest:
    """A context that catches SIGTERM while a run steps (and puts back the previous
    handler after). ``requested`` tells whether the signal came. Outside the main thread
    (where Python cannot install handlers) it never comes."""

    def __init__(self, signum: int = signal.SIGTERM):
        self.signum = signum
        self.requested = False
        self._previous = None

    def _handle(self, signum, frame) -> None:
        self.requested = True

    def __enter__(self) -> "StopRequest":
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(self.signum, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(self.signum, self._previous)
            self._previous = None
