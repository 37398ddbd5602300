"""TrajectoryModel: online prediction from a SensorFrame, file round trip, bad files."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
import torch

from testbed.datatypes import CanFrame, GnssFrame, ImuFrame, Prediction, SensorFrame
from testbed.errors import InputError
from testbed.predict.model import EXPERTS, ModelSpec, TrajectoryModel


def frame(*, can_valid: bool = True, images: bool = True, speed: float = 8.0) -> SensorFrame:
    t = np.linspace(-3.0, 0.0, 31)
    past = np.stack([speed * t, np.zeros_like(t)], axis=1)
    nan = float("nan")
    can = CanFrame(0.1, 0.2, 0.0, speed) if can_valid else CanFrame(nan, nan, nan, nan, False)
    rng = np.random.default_rng(0)
    imgs = {c: rng.integers(0, 255, (96, 128, 3), dtype=np.uint8)
            for c in ("front", "left", "right")} if images else None
    return SensorFrame(12.3, can, ImuFrame(0.05, 0.0, 0.4, speed), GnssFrame(0.0, 0.0, 0.0),
                       past, t, imgs)


@pytest.fixture(scope="module")
def model() -> TrajectoryModel:
    torch.manual_seed(0)
    return TrajectoryModel(ModelSpec()).eval()


def test_prediction_shapes_and_odometry_known_answer(model: TrajectoryModel) -> None:
    p = model.predict(frame(), torch.Generator().manual_seed(1))
    assert isinstance(p, Prediction)
    h = len(model.spec.horizons_s)
    assert h == 30
    assert p.experts == EXPERTS
    assert p.mean_xy.shape == (2, h, 2)
    assert p.samples_xy.shape == (model.spec.samples, h, 2)
    assert np.all(np.isfinite(p.mean_xy))
    assert np.all(p.error_m >= 0.0)
    # CTRV at 8 m/s and 0.05 rad/s: after 3 s, x = v sin(w t) / w
    w, v, t = 0.05, 8.0, 3.0
    assert p.mean_xy[1, -1, 0] == pytest.approx(v * np.sin(w * t) / w, rel=1e-9)
    assert p.mean_xy[1, -1, 1] == pytest.approx(v * (1 - np.cos(w * t)) / w, rel=1e-9)


def test_missing_sensors_do_not_crash(model: TrajectoryModel) -> None:
    p = model.predict(frame(can_valid=False, images=False))
    assert np.all(np.isfinite(p.mean_xy))
    assert np.all(np.isfinite(p.error_m))


def test_save_load_round_trip(model: TrajectoryModel, tmp_path: Path) -> None:
    path = tmp_path / "m.pt"
    model.meta["note"] = "x"
    model.save(path)
    back = TrajectoryModel.load(path)
    assert back.spec == model.spec
    assert back.meta == {"note": "x"}
    a = model.predict(frame(), torch.Generator().manual_seed(3))
    b = back.predict(frame(), torch.Generator().manual_seed(3))
    np.testing.assert_array_equal(a.mean_xy, b.mean_xy)
    np.testing.assert_array_equal(a.samples_xy, b.samples_xy)
    np.testing.assert_array_equal(a.error_m, b.error_m)


class _Evil:
    def __reduce__(self) -> tuple[object, tuple[str]]:
        return (print, ("code ran",))


@pytest.mark.parametrize("content", [b"", b"not a model", b"\x80\x04K\x01."])
@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_garbage_file_is_refused(tmp_path: Path, content: bytes) -> None:
    path = tmp_path / "bad.pt"
    path.write_bytes(content)
    with pytest.raises(InputError, match=r"bad\.pt"):
        TrajectoryModel.load(path)


@pytest.mark.filterwarnings("ignore:Detected pickle protocol")
def test_loading_never_runs_code(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "evil.pt"
    torch.save({"format": "testbed-trajectory-model", "x": _Evil()}, path)
    with pytest.raises(InputError):
        TrajectoryModel.load(path)
    assert "code ran" not in capsys.readouterr().out
    path.write_bytes(pickle.dumps(_Evil()))
    with pytest.raises(InputError):
        TrajectoryModel.load(path)
    assert "code ran" not in capsys.readouterr().out


def test_wrong_version_and_missing_file(model: TrajectoryModel, tmp_path: Path) -> None:
    with pytest.raises(InputError, match="not found"):
        TrajectoryModel.load(tmp_path / "none.pt")
    path = tmp_path / "v.pt"
    model.save(path)
    payload = torch.load(path, weights_only=True)
    payload["version"] = 99
    torch.save(payload, path)
    with pytest.raises(InputError, match="version"):
        TrajectoryModel.load(path)
    payload["version"] = 1
    del payload["estimator"]
    torch.save(payload, path)
    with pytest.raises(InputError, match="does not match"):
        TrajectoryModel.load(path)


def test_short_past_is_extended_backwards(model: TrajectoryModel) -> None:
    # the first tick of an episode has a single past point
    f = frame()
    one = SensorFrame(0.0, f.can, f.imu, f.gnss, np.zeros((1, 2)), np.zeros(1), f.images)
    xy, t = model.full_past(one)
    assert t[0] == pytest.approx(-3.0)
    assert len(t) == 31
    np.testing.assert_allclose(xy[:, 0], 8.0 * t, atol=1e-12)  # straight back at 8 m/s
    p = model.predict(one)
    assert np.all(np.isfinite(p.mean_xy))


def test_compiled_model_matches_eager(model: TrajectoryModel) -> None:
    a = model.predict(frame(), torch.Generator().manual_seed(2))
    fast = TrajectoryModel(model.spec)
    fast.predictor.load_state_dict(model.predictor.state_dict())
    fast.estimator.load_state_dict(model.estimator.state_dict())
    b = fast.compile().predict(frame(), torch.Generator().manual_seed(2))
    np.testing.assert_allclose(a.mean_xy, b.mean_xy, atol=1e-5)
    np.testing.assert_allclose(a.error_m, b.error_m, atol=1e-5)


def test_reseed_makes_samples_repeatable(model: TrajectoryModel) -> None:
    a = [model.reseed(4).predict(frame()).samples_xy for _ in range(1)]
    a += [model.predict(frame()).samples_xy]
    b = [model.reseed(4).predict(frame()).samples_xy, model.predict(frame()).samples_xy]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], a[1])  # the stream moves on within an episode


@pytest.mark.parametrize(("shape", "size"), [((2, 3, 96, 128, 3), (32, 24)),
                                             ((1, 3, 96, 128, 3), (64, 48)),
                                             ((3, 96, 128, 3), (40, 30)),
                                             ((2, 3, 100, 130, 3), (32, 24))])
def test_resize_images_equals_one_resize_per_image(shape: tuple[int, ...],
                                                   size: tuple[int, int]) -> None:
    import cv2

    from testbed.predict.model import resize_images

    x = np.random.default_rng(0).integers(0, 256, shape, dtype=np.uint8)
    flat = x.reshape(-1, *shape[-3:])
    each = np.stack([cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in flat])
    np.testing.assert_array_equal(resize_images(x, size),
                                  each.reshape(*shape[:-3], size[1], size[0], 3))
