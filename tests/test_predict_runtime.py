"""The online runtime: the exported graph's cache, and the sampler inside the graph."""

from __future__ import annotations

import multiprocessing as mp
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from testbed.predict.mixture import positive_weights
from testbed.predict.model import ModelSpec, TrajectoryModel
from testbed.predict.runtime import _cached
from tests.test_predict_model import frame


def _model(components: int = 1) -> TrajectoryModel:
    torch.manual_seed(0)
    return TrajectoryModel(replace(ModelSpec(), components=components)).eval()


def test_export_is_cached_and_a_broken_cache_file_is_replaced(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("TESTBED_CACHE", str(tmp_path))
    model = _model()
    eager = model.reseed(5).predict(frame())
    first = model.compile().reseed(5).predict(frame())
    files = list((tmp_path / "models").glob("*.onnx"))
    assert len(files) == 1
    np.testing.assert_allclose(first.mean_xy, eager.mean_xy, atol=1e-5)
    np.testing.assert_allclose(first.samples_xy, eager.samples_xy, atol=1e-4)
    graph = files[0].read_bytes()
    # from the cache: the same graph, the same predictions bit for bit
    again = model.compile().reseed(5).predict(frame())
    np.testing.assert_array_equal(again.samples_xy, first.samples_xy)
    # a truncated file is exported again and replaced
    files[0].write_bytes(graph[: len(graph) // 3])
    repaired = model.compile().reseed(5).predict(frame())
    np.testing.assert_array_equal(repaired.samples_xy, first.samples_xy)
    assert files[0].read_bytes() == graph
    # other weights: another graph, not the cached one
    with torch.no_grad():
        next(model.predictor.parameters()).add_(1.0)
    model.compile()
    assert len(list((tmp_path / "models").glob("*.onnx"))) == 2


def _export_slowly(path: Path, log: Path) -> bytes:
    """A cached session's bytes; an export takes 0.5 s and is written down in ``log``."""
    def export() -> bytes:
        with log.open("a") as fh:
            fh.write("export\n")
        time.sleep(0.5)
        return b"graph"

    out: bytes = _cached(path, export, lambda graph: graph)
    return out


def test_workers_starting_together_export_once(tmp_path: Path,
                                               capfd: pytest.CaptureFixture[str]) -> None:
    path, log = tmp_path / "models" / "m.onnx", tmp_path / "exports.log"
    ctx = mp.get_context("fork")
    procs = [ctx.Process(target=_export_slowly, args=(path, log)) for _ in range(3)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(30)
        assert p.exitcode == 0
    assert log.read_text().splitlines() == ["export"]  # the others waited, then read it
    assert path.read_bytes() == b"graph"
    # what the user is told, once: why the first episode takes longer, and where it went
    err = capfd.readouterr().err
    assert err.count("exporting the predictor for ONNX Runtime") == 1
    assert str(path.parent) in err
    # a cache that cannot be made (a file where the folder should be) still gives a session
    blocked = tmp_path / "file"
    blocked.write_text("")
    assert _export_slowly(blocked / "models" / "m.onnx", log) == b"graph"


def test_a_lock_that_cannot_be_had_does_not_stop_the_export(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """A read-only cache folder, or another export hanging past the wait: this process
    exports on its own."""
    from filelock import FileLock, Timeout

    log = tmp_path / "exports.log"
    for error in (PermissionError(13, "read-only"), Timeout("m.onnx.lock")):
        def refuse(self: FileLock, *args: object, error: Exception = error,
                   **kwargs: object) -> None:
            raise error

        monkeypatch.setattr(FileLock, "acquire", refuse)
        path = tmp_path / type(error).__name__ / "m.onnx"
        assert _export_slowly(path, log) == b"graph"
    assert log.read_text().splitlines() == ["export", "export"]


def test_sampler_picks_each_component_by_its_cumulative_weight() -> None:
    model = _model(components=3)
    joint = model._joint().eval()
    inputs = model.frame_inputs(frame())
    with torch.no_grad():
        raw_w, means, _ = joint.predictor(inputs)
        w = positive_weights(raw_w)[0]
        w = (w / w.sum()).double().numpy()
        cdf = np.cumsum(w)
        # just below and at each boundary, and the ends of [0, 1)
        u = np.array([0.0, cdf[0] - 1e-4, cdf[0] + 1e-4, cdf[1] - 1e-4, cdf[1] + 1e-4,
                      0.9999])
        expected = np.searchsorted(cdf, u, side="right")
        s = len(u)
        _, samples, _ = joint(inputs, torch.as_tensor(u, dtype=torch.float32),
                              torch.zeros(s, model.spec.future_dim))
        at_means = model.positions(means[0]).numpy()  # [K, H, 2]
    np.testing.assert_allclose(samples.numpy(), at_means[expected], atol=1e-6)
    assert set(expected.tolist()) == {0, 1, 2}


def test_samples_spread_as_the_components_std() -> None:
    model = _model()
    joint = model._joint().eval()
    inputs = model.frame_inputs(frame())
    n = 4000
    eps = torch.randn(n, model.spec.future_dim, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        _, means, log_std = joint.predictor(inputs)
        _, samples, _ = joint(inputs, torch.zeros(n), eps)
        mean_xy = model.positions(means[0, 0]).numpy()
        # the coefficients' std maps to positions through the (linear) basis
        f = model._future_matrix.float().numpy()  # [H, degree + 1]
        std = torch.exp(log_std[0, 0]).reshape(-1, 2).numpy()  # [degree + 1, 2]
    expected_std = np.sqrt((f**2) @ std**2)  # [H, 2]
    np.testing.assert_allclose(samples.numpy().mean(0), mean_xy,
                               atol=4 * expected_std.max() / np.sqrt(n) + 1e-6)
    np.testing.assert_allclose(samples.numpy().std(0), expected_std, rtol=0.1)


def test_a_model_drawing_no_samples_compiles(tmp_path: Path,
                                             monkeypatch: pytest.MonkeyPatch) -> None:
    # ONNX Runtime cannot take zero-sized inputs; the runtime feeds one sample and drops it
    monkeypatch.setenv("TESTBED_CACHE", str(tmp_path))
    torch.manual_seed(0)
    model = TrajectoryModel(replace(ModelSpec(), samples=0)).eval()
    eager = model.predict(frame())
    online = model.compile().predict(frame())
    assert eager.samples_xy.shape == online.samples_xy.shape == (0, 30, 2)
    np.testing.assert_allclose(online.mean_xy, eager.mean_xy, atol=1e-5)
    np.testing.assert_allclose(online.error_m, eager.error_m, atol=1e-5)
