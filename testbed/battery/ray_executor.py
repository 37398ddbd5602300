"""Run a battery's units on Ray (``testbed battery ... --executor ray [--address ADDR]``).

The same contract as :class:`~testbed.battery.executor.LocalExecutor`: every unit runs
:func:`~testbed.battery.executor.run_unit` (the same episode function, the same rows) in
a fresh worker process (a Ray task with ``max_calls=1``: libsumo runs one simulation per
process and can SIGSEGV on a malformed network), ``num_cpus=1``, never retried; a worker
that dies gives a failed row ``worker process died (SIGSEGV)`` (the signal read from the
worker's faulthandler output when its log is on this machine) and one that runs past
``unit.timeout_s`` is force-cancelled (its worker killed) and gives ``timed out ...``.
Rows come back through Ray and are yielded in order of completion.

Ray is optional (``pip install 'testbed[ray]'``) and imported only here, when an executor
is made.

Security. The testbed never starts a Ray head that listens beyond loopback, and keeps
Ray's token authentication (Ray >= 2.52, https://docs.ray.io/en/latest/ray-security/
token-auth.html) on:

- Without ``address`` it starts a private, single-machine Ray instance: node IP 127.0.0.1
  (Ray's macOS/Windows single-machine mode, ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0``; on
  Linux Ray otherwise resolves 127.0.0.1 to the machine's reachable address, and its GCS,
  raylet and worker gRPC servers bind the node IP), no dashboard, and
  ``RAY_AUTH_MODE=token`` with a random token made for this process (in the environment
  only, never written to disk; both stay set after the run, as Ray caches them per
  process). It checks after start-up that the GCS address is a loopback one and that
  token authentication is on, and stops the instance otherwise; the instance is shut down
  when :meth:`RayExecutor.run` ends (also on KeyboardInterrupt).
- With ``address`` (a running cluster's GCS address ``HOST:PORT``, or ``auto``) it
  connects with ``RAY_AUTH_MODE=token`` (refusing ``RAY_AUTH_MODE`` set to anything
  else) and the user's token, which Ray reads from ``RAY_AUTH_TOKEN``, the file named by
  ``RAY_AUTH_TOKEN_PATH``, or ``~/.ray/auth_token`` (``ray get-auth-token`` prints or
  makes it), in that order. The cluster is left running; only this driver disconnects.

On a cluster, testbed (same version) must be installed on every node: tasks import it from
the installed package, nothing is shipped. Episode files are written on the node that ran
the episode, under ``unit.out_dir``: use a filesystem shared by all nodes for the battery's
folder if you want the logs (the rows come back through Ray regardless). Scenario and
model paths must resolve on the nodes too. A unit's time limit counts from submission, and
at most as many units as the cluster has CPUs are in flight, so on a cluster shared with
other jobs a unit that waits for a CPU spends part of its limit waiting.
"""

from __future__ import annotations

import contextlib
import faulthandler
import glob
import ipaddress
import logging
import os
import secrets
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from typing import Any

from testbed.battery.executor import Unit, failed_row, run_unit

INSTALL_HINT = "pip install 'testbed[ray]'"

#: The line a task writes to its stderr before the episode (finds its log after a crash).
_MARKER = "testbed-unit-start"

#: faulthandler's header line for each fatal signal it reports.
_FATAL = {"Segmentation fault": "SIGSEGV", "Aborted": "SIGABRT", "Bus error": "SIGBUS",
          "Floating-point exception": "SIGFPE", "Floating point exception": "SIGFPE",
          "Illegal instruction": "SIGILL"}

#: Object store of the local instance: rows are small (Ray's minimum is 75 MiB).
_OBJECT_STORE_BYTES = 128 * 1024 * 1024

#: The local instance's token: one per process (Ray's token loader caches the first one).
_local_token: str | None = None

RowFn = Callable[[Unit], dict[str, Any]]


def _import_ray() -> Any:
    try:
        import ray
    except ImportError as exc:
        raise ImportError(f"the Ray executor needs Ray: {INSTALL_HINT}") from exc
    return ray


def _task(fn: RowFn, unit: Unit) -> dict[str, Any]:
    """Ray task body: one unit in this (fresh) worker process."""
    print(f"{_MARKER} {unit.key}", file=sys.stderr, flush=True)
    faulthandler.enable()  # a SIGSEGV in libsumo leaves its name in the worker's log
    try:
        return fn(unit)
    except BaseException as exc:  # anything that escapes run_unit
        return failed_row(unit, f"{type(exc).__name__}: {exc}", traceback.format_exc())


def _is_loopback(host_port: str) -> bool:
    host = host_port.rsplit(":", 1)[0].strip("[]") if ":" in host_port else host_port
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


@dataclass
class _Running:
    unit: Unit
    started: float


class RayExecutor:
    """Units as Ray tasks, a fresh worker process each (see the module doc).

    Args:
        workers: most units in flight. None: this machine's CPUs for a local instance, the
            cluster's CPUs with ``address``. With ``address`` it is also capped at the
            cluster's CPUs (a queued unit's time limit would run while it waits).
        address: a running Ray cluster's address; None starts a private loopback instance
            with ``workers`` CPUs for the duration of :meth:`run`.
        fn: the unit function run in each task (tests; default
            :func:`~testbed.battery.executor.run_unit`); must be picklable.
    """

    def __init__(self, workers: int | None = None, address: str | None = None, *,
                 fn: RowFn = run_unit) -> None:
        if workers is not None and workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.address = address
        self.fn = fn
        self._ray = _import_ray()  # fail before any episode runs when Ray is missing

    def run(self, units: Sequence[Unit]) -> Iterator[tuple[Unit, dict[str, Any]]]:
        ray = self._ray
        if ray.is_initialized():
            raise RuntimeError("Ray is already initialised in this process; the Ray "
                               "executor starts or connects its own")
        env = _Env()
        running: dict[Any, _Running] = {}
        try:
            slots = self._start(ray, env) if self.address is None else self._connect(ray, env)
            remote = ray.remote(num_cpus=1, max_calls=1, max_retries=0,
                                retry_exceptions=False)(_task)
            fn_ref = ray.put(self.fn)
            pending = list(reversed(units))
            while pending or running:
                while pending and len(running) < slots:
                    unit = pending.pop()
                    ref = remote.options(name=f"testbed-{unit.key}").remote(fn_ref, unit)
                    running[ref] = _Running(unit, time.monotonic())
                yield from self._collect(ray, running)
        finally:
            for ref in running:  # interrupted: no orphan simulations
                with contextlib.suppress(Exception):  # shutting down anyway
                    ray.cancel(ref, force=True)
            if ray.is_initialized():
                ray.shutdown()  # stops a local instance; only disconnects from a cluster
            env.restore()

    # -- start / connect -------------------------------------------------------------

    def _start(self, ray: Any, env: _Env) -> int:
        """A private single-machine instance on loopback with token auth on."""
        global _local_token
        import ray._private.ray_constants as ray_constants

        if _local_token is None:
            _local_token = secrets.token_urlsafe(32)
        # Kept after the run: Ray's C++ side caches the mode and token per process, so a
        # later ray.init() here must see the same ones (with the mode restored and no
        # token, Ray's GCS would abort at start).
        os.environ["RAY_AUTH_MODE"] = "token"
        os.environ["RAY_AUTH_TOKEN"] = _local_token
        os.environ.pop("RAY_AUTH_TOKEN_PATH", None)
        # Ray reads this at import: the Python side (node IP) is patched, the processes it
        # starts read the variable.
        env.set("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
        env.patch(ray_constants, "ENABLE_RAY_CLUSTER", False)
        os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # a private instance
        slots = self.workers or os.cpu_count() or 1
        ray.init(num_cpus=slots, num_gpus=0, include_dashboard=False, log_to_driver=False,
                 logging_level=logging.WARNING, _node_ip_address="127.0.0.1",
                 object_store_memory=_OBJECT_STORE_BYTES)
        gcs = str(ray.get_runtime_context().gcs_address)
        node_ip = str(ray.util.get_node_ip_address())
        if not (_is_loopback(gcs) and _is_loopback(node_ip)):
            ray.shutdown()
            raise RuntimeError(f"the local Ray instance came up on {gcs} (node {node_ip}), "
                               "not loopback; stopped it")
        if not _token_auth_on():
            ray.shutdown()
            raise RuntimeError("the local Ray instance came up without token "
                               "authentication; stopped it")
        return slots

    def _connect(self, ray: Any, env: _Env) -> int:
        """Connect to a running cluster, token authentication on."""
        mode = os.environ.get("RAY_AUTH_MODE")
        if mode not in (None, "", "token"):
            raise RuntimeError(f"RAY_AUTH_MODE={mode}: the testbed keeps Ray's token "
                               "authentication on (RAY_AUTH_MODE=token)")
        os.environ["RAY_AUTH_MODE"] = "token"  # kept after the run, as in _start
        try:
            ray.init(address=self.address, log_to_driver=False,
                     logging_level=logging.WARNING)
        except ConnectionError as exc:  # AuthenticationError is one
            raise RuntimeError(
                f"could not connect to the Ray cluster at {self.address}: {exc}\n"
                "The testbed connects with token authentication: give the cluster's token "
                "in RAY_AUTH_TOKEN, in a file named by RAY_AUTH_TOKEN_PATH, or in "
                "~/.ray/auth_token (`ray get-auth-token` on the head node prints it)."
            ) from exc
        cpus = max(1, int(ray.cluster_resources().get("CPU", 1)))
        return min(self.workers, cpus) if self.workers else cpus

    # -- results ---------------------------------------------------------------------

    def _collect(self, ray: Any, running: dict[Any, _Running]
                 ) -> Iterator[tuple[Unit, dict[str, Any]]]:
        now = time.monotonic()
        deadline = min(r.started + r.unit.timeout_s for r in running.values())
        refs = list(running)
        ready, _ = ray.wait(refs, num_returns=1, timeout=max(0.0, min(1.0, deadline - now)))
        if ready:  # everything else that is done too
            ready, _ = ray.wait(refs, num_returns=len(refs), timeout=0)
        for ref in ready:
            r = running.pop(ref)
            yield r.unit, self._row(ray, ref, r.unit)
        now = time.monotonic()
        for ref, r in list(running.items()):
            if now - r.started > r.unit.timeout_s:
                ray.cancel(ref, force=True)
                del running[ref]
                yield r.unit, failed_row(
                    r.unit, f"timed out after {r.unit.timeout_s:g} s (worker killed)",
                    _worker_log_tail(ray, r.unit))

    def _row(self, ray: Any, ref: Any, unit: Unit) -> dict[str, Any]:
        exc_types = ray.exceptions
        try:
            row: dict[str, Any] = ray.get(ref)
            return row
        except exc_types.RayTaskError as exc:  # raised in the task outside fn
            cause = exc.cause if getattr(exc, "cause", None) is not None else exc
            return failed_row(unit, f"{type(cause).__name__}: {_first_line(cause)}",
                              str(exc))
        except (exc_types.WorkerCrashedError, exc_types.NodeDiedError,
                exc_types.LocalRayletDiedError, exc_types.OutOfMemoryError) as exc:
            tail = _worker_log_tail(ray, unit)
            sig = _signal_in(tail)
            what = sig or type(exc).__name__
            return failed_row(unit, f"worker process died ({what})",
                              f"{type(exc).__name__}: {exc}\n{tail}")
        except exc_types.RayError as exc:  # e.g. the unit could not be unpickled on the
            # node (RaySystemError: No module named 'testbed': testbed not installed there)
            return failed_row(unit, f"ray error ({type(exc).__name__}): {_first_line(exc)}",
                              str(exc))


def _first_line(exc: BaseException) -> str:
    lines = str(exc).strip().splitlines()
    return lines[0] if lines else ""


def _token_auth_on() -> bool:
    try:
        from ray._private.authentication.authentication_utils import is_token_auth_enabled
    except ImportError:
        return False
    return bool(is_token_auth_enabled())


def _worker_log_tail(ray: Any, unit: Unit, n: int = 2000) -> str:
    """The tail of the Ray worker log (stderr) that ran ``unit``, when it is on this
    machine (always for a local instance); "" otherwise."""
    try:
        logs = ray._private.worker.global_worker.node.get_logs_dir_path()
    except Exception:  # best effort
        return ""
    marker = f"{_MARKER} {unit.key}\n".encode()
    for path in sorted(glob.glob(os.path.join(logs, "worker-*.err")),
                       key=lambda p: -os.path.getmtime(p)):
        try:
            with open(path, "rb") as fh:
                data = fh.read()
        except OSError:
            continue
        at = data.find(marker)
        if at >= 0:
            return data[at + len(marker):][-n:].decode("utf-8", "replace")
    return ""


def _signal_in(tail: str) -> str | None:
    """The fatal signal named by faulthandler's ``Fatal Python error: ...`` line."""
    for line in tail.splitlines():
        if line.startswith("Fatal Python error: "):
            what = line.removeprefix("Fatal Python error: ").strip()
            return _FATAL.get(what, what)
    return None


class _Env:
    """Environment variables and module attributes set for a run, restored after it."""

    def __init__(self) -> None:
        self._env: dict[str, str | None] = {}
        self._attrs: list[tuple[Any, str, Any]] = []

    def set(self, name: str, value: str | None) -> None:
        self._env.setdefault(name, os.environ.get(name))
        if value is None:
            os.environ.pop(name, None)
        else:
            os.environ[name] = value

    def patch(self, obj: Any, name: str, value: Any) -> None:
        self._attrs.append((obj, name, getattr(obj, name)))
        setattr(obj, name, value)

    def restore(self) -> None:
        for name, value in self._env.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        for obj, name, value in reversed(self._attrs):
            setattr(obj, name, value)
        self._env.clear()
        self._attrs.clear()
