"""A writer killed with SIGKILL leaves a partial log that gives back every flushed tick."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from testbed.logs import find_log, partial_path, read_log

_CHILD = """
import os, sys, time
from pathlib import Path
from testbed.datatypes import AppliedControl, DriverInput, EgoState
from testbed.logs import EpisodeLogWriter

out, marker = Path(sys.argv[1]), Path(sys.argv[2])
# Periodic flushing disabled: the explicit flush after each tick is what the marker vouches for.
log = EpisodeLogWriter(out, flush_every_messages=10**9, flush_every_s=1e9)
k = 0
while True:
    t = 0.1 * k
    log.write_ego(t, EgoState(x_m=float(k), y_m=0.5, heading_rad=0.1, speed_mps=5.0))
    log.write_driver(t, DriverInput(0.0, 0.3, 0.0))
    log.write_control(t, AppliedControl(0.0, 1.0))
    log.flush()
    tmp = marker.with_suffix(".tmp")
    tmp.write_text(str(k))
    os.replace(tmp, marker)
    k += 1
    time.sleep(0.002)
"""


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs SIGKILL")
def test_sigkill_recovers_every_flushed_tick(tmp_path: Path) -> None:
    out, marker = tmp_path / "episode.mcap", tmp_path / "flushed"
    child = subprocess.Popen([sys.executable, "-c", _CHILD, str(out), str(marker)])
    try:
        deadline = time.monotonic() + 15.0
        flushed = -1
        while flushed < 20:
            assert child.poll() is None, "writer exited early"
            assert time.monotonic() < deadline, "writer never flushed 20 ticks"
            if marker.exists():
                flushed = int(marker.read_text())
            time.sleep(0.01)
    finally:
        os.kill(child.pid, signal.SIGKILL)
        child.wait()
    assert child.returncode == -signal.SIGKILL
    assert not out.exists()
    assert partial_path(out).exists()

    log = find_log(tmp_path)
    assert not log.complete
    assert log.path == partial_path(out)
    # Tick k is flushed before marker k is written, so ticks 0..flushed must all be back,
    # in order, with nothing half-written.
    assert len(log.ego) >= flushed + 1
    assert [e.x_m for _, e in log.ego] == [float(k) for k in range(len(log.ego))]
    assert len(log.driver) >= flushed + 1
    assert len(log.control) >= flushed + 1
    assert read_log(partial_path(out), allow_partial=True).ego == log.ego


def test_cut_anywhere_recovers_a_prefix(tmp_path: Path) -> None:
    # Wherever a kill cuts the file (mid-chunk, mid-length field), the recovered ticks are
    # a prefix of what was written, never an error or a half-written tick.
    from testbed.datatypes import EgoState
    from testbed.logs import EpisodeLogWriter

    out = tmp_path / "episode.mcap"
    with EpisodeLogWriter(out, flush_every_messages=5) as log:
        for k in range(30):
            log.write_ego(0.1 * k, EgoState(x_m=float(k), y_m=0.0, heading_rad=0.0,
                                            speed_mps=1.0))
    full = out.read_bytes()
    partial = partial_path(out)
    recovered_counts = []
    for cut in range(0, len(full) - 8, max(1, len(full) // 97)):
        partial.write_bytes(full[:cut])
        log_back = read_log(partial, allow_partial=True)
        assert not log_back.complete
        assert [e.x_m for _, e in log_back.ego] == [float(k) for k in range(len(log_back.ego))]
        recovered_counts.append(len(log_back.ego))
    assert recovered_counts == sorted(recovered_counts)
    assert recovered_counts[-1] == 30
