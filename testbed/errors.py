"""Errors the testbed raises on purpose, each naming what is wrong."""

from __future__ import annotations

from pathlib import Path


class TestbedError(Exception):
    """Base of all deliberate testbed errors."""


class InputError(TestbedError):
    """Bad user input: a scenario file, a CLI argument, a network or route file.

    The CLI turns it into exit code 2 with this one message.
    """

    def __init__(self, source: str | Path, field: str, message: str) -> None:
        self.source = str(source)
        self.field = field
        self.message = message
        where = f"{self.source}: {field}" if field else self.source
        super().__init__(f"{where}: {message}")


class SimulationError(TestbedError):
    """The simulator failed while running (not the user's input)."""


class SimulationAlreadyRunning(SimulationError):
    """A second simulation was started in a process that already runs one."""


_CRASH_STREAMS: list[object] = []


def report_crashes_to(fd: int) -> None:
    """Print the Python stack to descriptor ``fd`` when a fatal signal kills the process
    (libsumo's SIGSEGV on a malformed network), via faulthandler.

    ``fd`` should not be 2: SUMO's start-up runs with descriptor 2 redirected into a
    temporary file, where a report would be lost. Disabled first, because ``enable()`` on
    an enabled handler only swaps the file, and a library (Ray's core worker) may have
    replaced the signal handlers since it was enabled.
    """
    import faulthandler
    import os

    stream = os.fdopen(fd, "w")
    faulthandler.disable()
    faulthandler.enable(stream)
    _CRASH_STREAMS[:] = [stream]  # open while the handler writes to it
