"""The Ray executor against a real local Ray instance (CI installs ``testbed[ray]``)."""

from __future__ import annotations

import dataclasses
import ipaddress
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from testbed.battery.executor import LocalExecutor, Unit, run_unit
from testbed.battery.spec import plan
from testbed.scenario import Mode

ROOT = Path(__file__).resolve().parents[1]

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'testbed[ray]')")

from testbed.battery.ray_executor import RayExecutor  # noqa: E402 - needs ray

#: Wall-clock columns (and the folder) differ between two runs of the same unit.
CLOCK = {"wall_s", "peak_rss_mb", "mpc_p50_ms", "mpc_p99_ms", "mpc_solve_ms", "out_dir"}


@pytest.fixture(autouse=True)
def _test_helpers_by_value() -> Any:
    """The helpers below travel to Ray workers by value (tests/ is not importable there)."""
    module = sys.modules[__name__]
    ray.cloudpickle.register_pickle_by_value(module)
    yield
    ray.cloudpickle.unregister_pickle_by_value(module)


def _units(tmp: Path, n: int = 2, **kw: Any) -> list[Unit]:
    """The smoke battery's first ``n`` jobs, driver-only, shortened (a few seconds each)."""
    _, jobs = plan(ROOT / "scenarios" / "batteries" / "smoke.yaml")
    units = []
    for job in jobs[:n]:
        sc = job.scenario
        short = dataclasses.replace(
            sc, duration_s=25.0, traffic=dataclasses.replace(sc.traffic, warmup_s=(5.0, 10.0)))
        units.append(Unit(dataclasses.replace(job, scenario=short), Mode.DRIVER_ONLY,
                          out_dir=str(tmp / job.id), **kw))
    return units


def _strip(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if k not in CLOCK}


# -- what the Ray processes listen on ---------------------------------------------------

def _listening(pids: set[int]) -> list[str]:
    """``ip:port`` of the TCP sockets the given processes listen on (from /proc)."""
    inodes: set[str] = set()
    for pid in pids:
        fd_dir = Path(f"/proc/{pid}/fd")
        try:
            for fd in fd_dir.iterdir():
                link = os.readlink(fd)
                if link.startswith("socket:["):
                    inodes.add(link[8:-1])
        except OSError:
            continue
    out = []
    for table, width in (("/proc/net/tcp", 4), ("/proc/net/tcp6", 16)):
        for line in Path(table).read_text().splitlines()[1:]:
            f = line.split()
            if f[3] != "0A" or f[9] not in inodes:  # 0A: LISTEN
                continue
            hexip, port = f[1].split(":")
            raw = bytes.fromhex(hexip)
            # /proc stores each 32-bit word in host (little-endian) order
            ip = b"".join(raw[i:i + 4][::-1] for i in range(0, width, 4))
            addr = ipaddress.ip_address(ip)
            if isinstance(addr, ipaddress.IPv6Address) and addr.ipv4_mapped:
                addr = addr.ipv4_mapped
            out.append(f"{addr}:{int(port, 16)}")
    return out


def _descendants(pid: int) -> set[int]:
    children: dict[int, list[int]] = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        ppid = int(text.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(stat.parent.name))
    seen, todo = set(), [pid]
    while todo:
        p = todo.pop()
        if p not in seen:
            seen.add(p)
            todo.extend(children.get(p, []))
    return seen

# -- one local instance: the local executor's rows, dead and stuck workers, loopback only,
#    token auth (one Ray start: it is the slow part)

CRASH_KEY: list[str] = [""]
STALL_KEY: list[str] = [""]


def _crash_stall_or_run(unit: Unit) -> dict[str, Any]:
    """The unit function seam: SIGSEGV (what libsumo does on a malformed network), hang,
    or the real episode (``run_unit``) and the worker's pid."""
    if unit.key == CRASH_KEY[0]:
        os.kill(os.getpid(), signal.SIGSEGV)
    if unit.key == STALL_KEY[0]:
        time.sleep(120)
    return {**run_unit(unit), "worker_pid": os.getpid()}


#: A second driver that connects to the running instance through ``address``.
CONNECT = """
import pickle, sys
from testbed.battery.ray_executor import RayExecutor

def stand_in(unit):
    return {"key": unit.key, "failed": False}

with open(sys.argv[2], "rb") as fh:
    units = pickle.load(fh)
rows = list(RayExecutor(address=sys.argv[1], fn=stand_in).run(units))
print("ROWS", [r for _, r in rows])
"""

INTRUDER = "import ray, sys; ray.init(address=sys.argv[1]); print(ray.cluster_resources())"


def _client(code: str, *args: str, token: str | None) -> tuple[int | None, str, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("RAY_AUTH")}
    env["HOME"] = args[-1]  # no ~/.ray/auth_token of the user's
    if token is not None:
        env["RAY_AUTH_TOKEN"] = token
    try:
        res = subprocess.run([sys.executable, "-c", code, *args], env=env,
                             capture_output=True, text=True, timeout=120)
    except subprocess.TimeoutExpired:
        return None, "", "timed out"
    return res.returncode, res.stdout, res.stderr[-3000:]


@pytest.mark.skipif(not Path("/proc/net/tcp").exists(), reason="needs Linux /proc")
def test_ray_executor_on_a_local_instance(tmp_path: Path) -> None:
    from ray._private.authentication.authentication_utils import is_token_auth_enabled

    units = _units(tmp_path / "ray", n=4)  # two real episodes, then a crash and a hang
    units[3] = dataclasses.replace(units[3], timeout_s=5.0)
    CRASH_KEY[0], STALL_KEY[0] = units[2].key, units[3].key
    local = {u.key: r for u, r in LocalExecutor(2).run(
        [dataclasses.replace(u, out_dir=str(tmp_path / "local" / u.key)) for u in units[:2]])}
    env_before = {k: v for k, v in os.environ.items() if k.startswith("RAY_")}
    rows: dict[str, dict[str, Any]] = {}
    seen: dict[str, Any] = {}
    for unit, row in RayExecutor(2, fn=_crash_stall_or_run).run(units):
        rows[unit.key] = row
        if seen:
            continue
        # the instance is up while the generator runs: look at it once
        gcs = ray.get_runtime_context().gcs_address
        seen["gcs"], seen["node_ip"] = gcs, ray.util.get_node_ip_address()
        seen["auth"], seen["mode"] = is_token_auth_enabled(), os.environ.get("RAY_AUTH_MODE")
        seen["listening"] = _listening(_descendants(os.getpid()))
        home = str(tmp_path / "home")
        seen["intruder"] = _client(INTRUDER, gcs, home, token="not-the-token")
        seen["anonymous"] = _client(INTRUDER, gcs, home, token=None)
        (tmp_path / "units.pkl").write_bytes(pickle.dumps(units[:1]))
        seen["connect"] = _client(CONNECT, gcs, str(tmp_path / "units.pkl"), home,
                                  token=os.environ["RAY_AUTH_TOKEN"])

    # the same rows as the local executor, each from a fresh worker process (max_calls=1)
    assert set(rows) == {u.key for u in units}
    assert len(local) == 2
    for key, row in local.items():
        assert not row["failed"], row["error_detail"]
        assert _strip(rows[key]) == {**_strip(row), "worker_pid": rows[key]["worker_pid"]}
        assert (Path(rows[key]["out_dir"]) / "summary.json").is_file()
    assert len({rows[u.key]["worker_pid"] for u in units[:2]}) == 2
    # dead and stuck workers are failed rows with their cause; the others finished
    crash, stall = rows[units[2].key], rows[units[3].key]
    assert crash["failed"]
    assert crash["error"] == "worker process died (SIGSEGV)"
    assert "Segmentation fault" in crash["error_detail"]
    assert stall["failed"]
    assert stall["error"].startswith("timed out after 5 s")

    # loopback only
    assert ipaddress.ip_address(seen["gcs"].rsplit(":", 1)[0]).is_loopback, seen["gcs"]
    assert ipaddress.ip_address(seen["node_ip"]).is_loopback
    assert seen["listening"], "found no listening sockets of the Ray processes"
    assert all(ipaddress.ip_address(a.rsplit(":", 1)[0]).is_loopback
               for a in seen["listening"]), seen["listening"]
    # token auth on: a client with a wrong token or none is turned away ...
    assert seen["auth"]
    assert seen["mode"] == "token"
    for who in ("intruder", "anonymous"):
        code, out, err = seen[who]
        assert code != 0, (who, out, err)
        assert "AuthenticationError" in err, (who, err)
    # ... and one with it connects (address=...), runs a unit and leaves the instance up
    code, out, err = seen["connect"]
    assert code == 0, err
    assert f"'key': '{units[0].key}'" in out

    # the instance is gone; the loopback setting is undone, token mode stays (Ray caches
    # it per process: a later ray.init() here starts with token auth too)
    assert not ray.is_initialized()
    loopback_var = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
    assert os.environ.get(loopback_var) == env_before.get(loopback_var)
    assert os.environ["RAY_AUTH_MODE"] == "token"
    from ray._private import ray_constants
    assert ray_constants.ENABLE_RAY_CLUSTER  # the loopback patch is undone


def test_unit_function_default_is_run_unit() -> None:
    """The test above goes through the seam; without it every unit runs ``run_unit``."""
    assert RayExecutor(1).fn is run_unit


def test_only_ray_executor_imports_ray() -> None:
    offenders = [p for p in (ROOT / "testbed").rglob("*.py")
                 if ("import ray" in p.read_text() or "from ray" in p.read_text())
                 and p.name != "ray_executor.py"]
    assert offenders == []
