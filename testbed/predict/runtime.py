"""The online runtime of the networks: one tick's graph exported to ONNX, run by ONNX
Runtime on one thread.

At batch 1 the networks' cost is per-operator overhead, not arithmetic. Measured here on
frames of the bench scenario (both networks and the tick's tensor work, one core):
TorchScript (traced and frozen) 0.7-1.1 ms a call, ONNX Runtime 0.2 ms. Its outputs match
torch's to about 1e-5 (float32 kernels that sum in another order); on one thread they are
the same from run to run, so an episode stays the same bit for bit.

Exporting takes about 1.7 s, and every episode of a battery runs in a fresh process that
loads the model again. So the exported graph is cached under ``cache_root()/models``,
keyed by a hash of everything it is made from (the weights, the spec, the versions of
torch and of the exporter); a worker then builds its session in about 30 ms. A cache
file that ONNX Runtime cannot read is exported again and replaced.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import sys
import warnings
from collections.abc import Callable, Iterator
from importlib.metadata import version
from pathlib import Path
from typing import Any

import numpy as np
import torch
from filelock import FileLock

from testbed.fileio import cache_root, write_atomic
from testbed.predict.batch import PredictorInputs

#: bump when the exported graph changes for the same weights (inputs, outputs, opset)
_EXPORT_FORMAT = "testbed-joint-onnx-3"
_OPSET = 17
INPUT_NAMES = ("past", "can", "imu", "images", "u", "eps")
OUTPUT_NAMES = ("mean_xy", "samples", "error_coeffs")


class _Flat(torch.nn.Module):
    """The joint module with its inputs as plain tensors (ONNX has no named tuples)."""

    def __init__(self, joint: torch.nn.Module) -> None:
        super().__init__()
        self.joint = joint

    def forward(self, past: torch.Tensor, can: torch.Tensor, imu: torch.Tensor,
                images: torch.Tensor, u: torch.Tensor, eps: torch.Tensor
                ) -> tuple[torch.Tensor, ...]:
        out: tuple[torch.Tensor, ...] = self.joint(PredictorInputs(past, can, imu, images),
                                                   u, eps)
        return out


def _key(joint: torch.nn.Module, spec: dict[str, Any]) -> str:
    h = hashlib.sha256()
    # the exporter's version from the package metadata: importing onnx takes about 1 s,
    # and only an export needs it
    for part in (_EXPORT_FORMAT, str(_OPSET), torch.__version__, version("onnx"),
                 json.dumps(spec, sort_keys=True)):
        h.update(part.encode())
        h.update(b"\0")
    for name, tensor in joint.state_dict().items():
        h.update(name.encode())
        h.update(str(tensor.dtype).encode())
        h.update(str(tuple(tensor.shape)).encode())
        h.update(tensor.detach().contiguous().numpy().tobytes())
    return h.hexdigest()[:32]


def export_onnx(joint: torch.nn.Module, example: tuple[torch.Tensor, ...]) -> bytes:
    """The ONNX graph of ``joint`` (in eval mode) at the shapes of ``example`` (its
    inputs flattened: the four of :class:`PredictorInputs`, then ``u`` and ``eps``)."""
    buf = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        # torch 2.13 deprecates the TorchScript-based exporter; the dynamo-based one
        # needs onnxscript as well. A file-like target is documented, but not typed.
        warnings.simplefilter("ignore")
        torch.onnx.export(_Flat(joint).eval(), example, buf,  # type: ignore[arg-type]
                          dynamo=False, opset_version=_OPSET, input_names=list(INPUT_NAMES),
                          output_names=list(OUTPUT_NAMES))
    return buf.getvalue()


class OnnxJoint:
    """``joint(inputs, u, eps)`` through ONNX Runtime: the same call and outputs (torch
    tensors) as the torch module it was exported from.

    Args:
        joint: the module (eval mode).
        example: its inputs, flattened (see :func:`export_onnx`), of the shapes it will
            be called with (batch 1 online).
        spec: the model's spec as a dict (part of the cache key).
        cache: the folder of exported graphs; None is ``cache_root()/models``.
    """

    def __init__(self, joint: torch.nn.Module, example: tuple[torch.Tensor, ...],
                 spec: dict[str, Any], cache: Path | None = None) -> None:
        import onnxruntime as ort

        options = ort.SessionOptions()
        options.intra_op_num_threads = 1
        options.inter_op_num_threads = 1
        options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        options.log_severity_level = 3  # errors only
        folder = cache if cache is not None else cache_root() / "models"
        path = folder / f"{_key(joint, spec)}.onnx"
        # ONNX Runtime dies (SIGFPE) on zero-sized inputs: a model drawing no samples is
        # exported and fed with one zero sample, which __call__ drops again
        *_, u, eps = example
        self._no_samples = len(u) == 0
        if self._no_samples:
            self._one = (np.zeros(1, np.float32), np.zeros((1, eps.shape[1]), np.float32))
            example = (*example[:4], *map(torch.from_numpy, self._one))

        def session(graph: bytes) -> Any:
            return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])

        self._session = _cached(path, lambda: export_onnx(joint, example), session)
        self._names = list(OUTPUT_NAMES)

    def __call__(self, inputs: PredictorInputs, u: torch.Tensor, eps: torch.Tensor
                 ) -> tuple[torch.Tensor, ...]:
        out = self.run(*(t.numpy() for t in (*inputs, u, eps)))
        return tuple(torch.from_numpy(o) for o in out)

    def run(self, *arrays: np.ndarray) -> tuple[np.ndarray, ...]:
        """The same call on numpy arrays (``INPUT_NAMES`` order), numpy outputs: the online
        predictor's path, with no torch tensor in between."""
        if self._no_samples:
            arrays = (*arrays[:4], *self._one)
        feeds = {name: np.ascontiguousarray(a) for name, a in
                 zip(INPUT_NAMES, arrays, strict=True)}
        mean_xy, samples, coeffs = self._session.run(self._names, feeds)
        return mean_xy, samples[:0] if self._no_samples else samples, coeffs


def _cached(path: Path, export: Callable[[], bytes], session: Callable[[bytes], Any]) -> Any:
    """A session of the graph cached at ``path``; exported (and cached) when the file is
    missing or unreadable. A cache that cannot be written is skipped, not an error.

    The export holds a lock file beside the cache, so that the workers of a battery that
    start together on a new model wait for one export instead of each doing it."""
    found = _session_of(path, session)
    if found is not None:
        return found
    with _export_lock(path):
        found = _session_of(path, session)  # exported meanwhile by another process
        if found is not None:
            return found
        print(f"testbed: exporting the predictor for ONNX Runtime (once per model, about "
              f"2 s; cached in {path.parent})", file=sys.stderr, flush=True)
        graph = export()
        with contextlib.suppress(OSError):
            write_atomic(path, graph)
    return session(graph)


#: how long a process waits for another one's export before exporting itself
EXPORT_WAIT_S = 300.0


@contextlib.contextmanager
def _export_lock(path: Path) -> Iterator[None]:
    """Held while ``path`` is exported: the lock file beside it, or nothing when that cannot
    be had (a cache folder that cannot be made or written, another export taking longer
    than ``EXPORT_WAIT_S``): then this process exports on its own, as without a cache."""
    lock: FileLock | None = None
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        lock = FileLock(f"{path}.lock", timeout=EXPORT_WAIT_S)
        lock.acquire()
    except OSError:  # filelock's Timeout is a TimeoutError, an OSError
        lock = None
    try:
        yield
    finally:
        if lock is not None:
            lock.release()


def _session_of(path: Path, session: Callable[[bytes], Any]) -> Any:
    """A session of the cached file at ``path``, or None if there is none that loads."""
    if not path.is_file():
        return None
    try:
        return session(path.read_bytes())
    except Exception:  # a truncated or foreign file: export again
        return None
