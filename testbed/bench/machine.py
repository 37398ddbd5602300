"""What a benchmark's figures were measured on: the ``machine`` entry of every bench JSON."""

from __future__ import annotations

import os
import platform
from importlib.metadata import PackageNotFoundError, version
from typing import Any

_PACKAGES = ("numpy", "torch", "casadi", "eclipse-sumo", "libsumo", "highway-env",
             "gymnasium", "opencv-python-headless", "mcap", "orjson")


def machine() -> dict[str, Any]:
    """CPU model, cores, platform, the load average just before, and library versions."""
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh
                       if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    versions: dict[str, str | None] = {"python": platform.python_version()}
    for pkg in _PACKAGES:
        try:
            versions[pkg] = version(pkg)
        except PackageNotFoundError:
            versions[pkg] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "load_average_1min_before": round(os.getloadavg()[0], 2), "versions": versions}


def steal_s() -> float | None:
    """CPU time the hypervisor gave to others while this VM's vCPUs wanted to run
    (``steal`` in /proc/stat), seconds since boot; None where there is no such figure."""
    try:
        with open("/proc/stat") as fh:
            fields = fh.readline().split()
        return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None
