"""What every episode imports, imported once in the parent before its workers are forked.

Each episode runs in a fresh process (libsumo: one simulation per process), and a fresh
process used to load torch, ONNX Runtime, CasADi, libsumo, highway-env and our loop
on its own: about 4 s a worker on this machine, against 3 s for a 40 s assisted episode's
ticks. Forked from a parent that has imported them, a worker starts with them loaded
(copy-on-write pages). Only imports: nothing is started or computed here (no simulation,
no torch op, no solver), so the children are as safe to fork as before: torch's own
data loaders fork from parents that have imported it the same way.

With the ``spawn`` start method (no ``fork`` on the platform) nothing is preloaded: the
children would import everything again anyway.
"""

from __future__ import annotations

import importlib
import multiprocessing as mp

#: the modules an episode's run imports that cost the most (with what they bring in)
MODULES = (
    "testbed.sim.sumo",  # libsumo
    "testbed.loop.episode",  # the loop, sensors, drivers, MCAP log
    "testbed.loop.outputs",  # matplotlib (trajectory.png), pyarrow
    "testbed.loop.setup",
    "testbed.control.copilot",  # CasADi, the MPC
    "testbed.sim.highway",  # highway-env, gymnasium
    "testbed.loop.assist",
    "testbed.predict.model",  # torch
    "onnxruntime",
)


def preload_for_workers() -> None:
    """Import :data:`MODULES` now, if workers will be forked."""
    if "fork" not in mp.get_all_start_methods():
        return
    for name in MODULES:
        importlib.import_module(name)
