"""What the command groups share: the parser that exits 2 on a bad argument, and the
checks of scenario and model files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from testbed.errors import InputError


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]
        self.print_usage(sys.stderr)
        print(f"testbed: error: {message}", file=sys.stderr)
        raise SystemExit(2)


def _scenario_files(paths: list[str]) -> None:
    """Refuse (by name) a scenario file that is not there."""
    for s in paths:
        if not Path(s).is_file():
            raise InputError(s, "", "scenario file not found")


def _model_file(value: str | None, gate_note: bool = True) -> str | None:
    """The ``--model`` file, resolved, once it has loaded (None without one); with
    ``gate_note``, the user is told when the co-pilot's gate was not tuned for it."""
    if not value:
        return None
    # lazy: the command's libraries load only when it runs (`testbed --help` stays light)
    from testbed.loop.assist import check_model, say_untuned_gate

    path = Path(value).resolve()
    check_model(path, "--model")
    if gate_note:
        say_untuned_gate(path)
    return str(path)
