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
