"""The trajectory model as one object: features, both networks, experts, arbiter, file format.

A :class:`TrajectoryModel` holds the variational predictor and the confidence estimator
with the :class:`ModelSpec` they were trained for, turns sensor data into network inputs
(the same function for training arrays and for one online :class:`SensorFrame`), and
``predict`` gives the loop a :class:`~testbed.datatypes.Prediction`.

Experts, in this order everywhere (``EXPERTS``): 0 the variational predictor (mean of its
mixture), 1 the odometry expert (CTRV from IMU speed and yaw rate).

Missing sensor values (a CAN dropout or an invalid IMU frame gives NaN) are imputed with
the training mean of that feature before normalisation, i.e. they enter the network as
"typical"; the odometry expert then falls back to the wheel speed and a zero yaw rate.

Model files are ``torch.save`` dictionaries of tensors and plain values, loaded with
``weights_only=True``: loading never runs code from the file.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import pickle
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import torch

from testbed.datatypes import Prediction, SensorFrame
from testbed.errors import InputError
from testbed.fileio import atomic_path
from testbed.predict.arbiter import UNCERTAIN_THRESHOLD_M, choose_from_errors
from testbed.predict.basis import PolynomialBasis
from testbed.predict.batch import CAMERAS, PredictorInputs
from testbed.predict.mixture import component_std, mixture_moments, positive_weights
from testbed.predict.networks import (
    ALL_CHILDREN,
    Child,
    ConfidenceEstimator,
    NetworkConfig,
    VariationalPredictor,
)
from testbed.predict.odometry import ctrv_arc, ctrv_positions, finite_1d

FloatArray = npt.NDArray[np.float64]
EXPERTS = ("variational", "odometry")
FORMAT = "testbed-trajectory-model"
FORMAT_VERSION = 1


@dataclass(frozen=True, slots=True)
class ModelSpec:
    """What a model predicts from what.

    Attributes:
        past_degree: Legendre degree of the past-trajectory basis (the paper: 2).
        future_degree: degree of the future basis; a 3 s turn needs more than 2.
        past_s, horizon_s: past window and prediction horizon.
        step_s: spacing of the horizons at which trajectories are evaluated.
        components: K, mixture components.
        image_size: (width, height) each camera is resized to before the CNN.
        threshold_m: the arbiter's "uncertain" level.
        samples: trajectory samples drawn per online prediction.
        network: architecture shared by both networks (its past_dim is set from the spec).
    """

    past_degree: int = 2
    future_degree: int = 4
    past_s: float = 3.0
    horizon_s: float = 3.0
    step_s: float = 0.1
    components: int = 3
    image_size: tuple[int, int] = (32, 24)
    threshold_m: float = UNCERTAIN_THRESHOLD_M
    samples: int = 32
    # A narrower CNN than NetworkConfig's default, on 32x24 images: training cost on a
    # 2-core CPU is the image child's (about 3x less at 8-16-16 channels, 4x less again at
    # 32x24 than at 64x48), and what the renders tell about the next 3 s (road layout,
    # signal colour, a car ahead) survives at that size.
    network: NetworkConfig = field(default_factory=lambda: NetworkConfig(
        image_channels=(8, 16, 16)))

    def __post_init__(self) -> None:
        if self.past_degree < 0 or self.future_degree < 0 or self.components < 1:
            raise ValueError("ModelSpec: degrees must be >= 0 and components >= 1")
        for name in ("past_s", "horizon_s", "step_s", "threshold_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ModelSpec.{name} must be > 0, got {v}")
        if min(self.image_size) < 8:
            raise ValueError(f"ModelSpec.image_size must be at least 8x8, got {self.image_size}")
        net = dataclasses.replace(self.network, past_dim=(self.past_degree + 1) * 2)
        object.__setattr__(self, "network", net)
        object.__setattr__(self, "image_size", tuple(int(v) for v in self.image_size))

    @property
    def horizons_s(self) -> FloatArray:
        """[H] evaluation horizons step_s, 2 step_s, ..., horizon_s."""
        n = round(self.horizon_s / self.step_s)
        return self.step_s * np.arange(1, n + 1, dtype=np.float64)

    @property
    def past_basis(self) -> PolynomialBasis:
        return PolynomialBasis(self.past_degree, self.past_s, start_s=-self.past_s)

    @property
    def future_basis(self) -> PolynomialBasis:
        return PolynomialBasis(self.future_degree, self.horizon_s)

    @property
    def future_dim(self) -> int:
        return (self.future_degree + 1) * 2

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["network"]["children"] = [str(c) for c in self.network.children]
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> ModelSpec:
        d = dict(d)
        net = dict(d.pop("network"))
        for key in ("image_channels", "trunk_widths", "children"):
            net[key] = tuple(net[key])
        return cls(**{**d, "image_size": tuple(d["image_size"]),
                      "network": NetworkConfig(**net)})


def use_threads(n: int) -> None:
    """Set torch's CPU threads (benchmarks pin everything to one core)."""
    torch.set_num_threads(n)


def resize_images(images: npt.NDArray[np.uint8], size: tuple[int, int]) -> npt.NDArray[np.uint8]:
    """[..., H, W, 3] uint8 camera images resized to (width, height) (area averaging)."""
    h, w = images.shape[-3:-1]
    if (w, h) == size:
        return images
    flat = images.reshape(-1, h, w, 3)
    if h % size[1] == 0 and w % size[0] == 0:
        # whole blocks: area averaging never mixes two images stacked one above the
        # other, so one call does them all (the same pixels, a third of the calls)
        out = cv2.resize(np.ascontiguousarray(flat).reshape(-1, w, 3),
                         (size[0], len(flat) * size[1]), interpolation=cv2.INTER_AREA)
    else:
        out = np.stack([cv2.resize(im, size, interpolation=cv2.INTER_AREA) for im in flat])
    return np.asarray(out, dtype=np.uint8).reshape(*images.shape[:-3], size[1], size[0], 3)


def past_coefficients(spec: ModelSpec, past_xy: npt.ArrayLike, past_t: npt.ArrayLike
                      ) -> FloatArray:
    """[B, P] past-trajectory coefficients of past_xy [B, N, 2] at times past_t [N] (<= 0)."""
    xy = np.asarray(past_xy, dtype=np.float64)
    coeffs = spec.past_basis.project_batch(np.asarray(past_t, dtype=np.float64), xy)
    return coeffs.reshape(xy.shape[0], -1)


class _Joint(torch.nn.Module):
    """Both networks and the tensor work of a tick behind one call, so that one exported
    graph serves it: the GMM, the variational mean's positions at the horizons, the
    trajectory samples and the estimator's error-curve coefficients. At batch 1 the cost
    is per-op overhead, so every op moved into the graph counts.

    The samples are of batch element 0 (online prediction is batch 1), drawn from the
    noise given: ``u`` [S] uniform in [0, 1) picks each sample's component by inverse
    CDF of the mixture weights, ``eps`` [S, D] standard normal scales its deviation."""

    def __init__(self, predictor: VariationalPredictor, estimator: ConfidenceEstimator,
                 future_matrix: torch.Tensor) -> None:
        super().__init__()
        self.predictor = predictor
        self.estimator = estimator
        self.register_buffer("future_matrix", future_matrix.float())  # [H, degree + 1]

    def forward(self, inputs: PredictorInputs, u: torch.Tensor, eps: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        raw_w, means, log_std = self.predictor(inputs)
        coeffs = self.estimator(inputs)  # [B, E, 3]
        w = positive_weights(raw_w)
        w = w / w.sum(dim=-1, keepdim=True)  # [B, K]
        mean = torch.einsum("bk,bkd->bd", w, means)  # [B, D], the mixture's mean
        c = mean.reshape(mean.shape[0], -1, 2)  # [B, degree + 1, 2]
        mean_xy = torch.einsum("hk,bkd->bhd", self.future_matrix, c)  # [B, H, 2]
        # component of each sample: how many of the first K - 1 cumulative weights u passes
        cdf = torch.cumsum(w[0], dim=0)[:-1]  # [K - 1]
        k = (u[:, None] >= cdf[None, :]).sum(dim=1)  # [S]
        draws = means[0, k] + component_std(log_std)[0, k] * eps  # [S, D]
        # the basis size is spelled out: with S = 0 a -1 in the reshape is ambiguous
        samples = torch.einsum("hk,skd->shd", self.future_matrix,
                               draws.reshape(draws.shape[0], means.shape[-1] // 2, 2))
        return mean_xy, samples, coeffs


@contextlib.contextmanager
def _native_convolutions() -> Iterator[None]:
    """Runs convolutions on ATen's own im2col + GEMM kernels instead of oneDNN's.

    At batch 1 on our tiny images (3 cameras of 3x24x32), a oneDNN convolution costs about
    160 us a call here, mostly set-up; the native kernel about a quarter of that, with the
    same outputs (six convolutions a tick went from ~1 ms to ~0.6 ms). Eager online prediction
    (a model not compiled) uses it; the flag is restored on exit.
    """
    previous = torch._C._get_mkldnn_enabled()
    torch._C._set_mkldnn_enabled(False)
    try:
        yield
    finally:
        torch._C._set_mkldnn_enabled(previous)


def _first_line(err: BaseException) -> str:
    lines = str(err).splitlines()
    return lines[0][:200] if lines else type(err).__name__


class TrajectoryModel:
    """The variational predictor, the confidence estimator and their spec."""

    def __init__(self, spec: ModelSpec | None = None, experts_children: tuple[Child, ...]
                 = ALL_CHILDREN, meta: dict[str, Any] | None = None) -> None:
        self.spec = spec or ModelSpec()
        net = dataclasses.replace(self.spec.network, children=experts_children)
        self.predictor = VariationalPredictor(net, self.spec.components, self.spec.future_dim)
        self.estimator = ConfidenceEstimator(self.spec.network, experts=len(EXPERTS))
        self.meta: dict[str, Any] = dict(meta or {})
        self._horizons_np = finite_1d(self.spec.horizons_s, "horizons_s")
        self._online: Any = None
        self._past_solver: tuple[bytes, FloatArray] | None = None
        self._generator = torch.Generator().manual_seed(0)
        self._future_matrix = torch.as_tensor(
            self.spec.future_basis.matrix(self.spec.horizons_s))  # [H, degree + 1]
        h = self.spec.horizons_s
        self._powers = np.stack([np.ones_like(h), h, h**2])  # [3, H]

    # -- features ---------------------------------------------------------------------------
    def inputs(self, past_coeffs: npt.ArrayLike, can: npt.ArrayLike, imu: npt.ArrayLike,
               images: npt.NDArray[np.uint8]) -> PredictorInputs:
        """Network inputs from arrays: past_coeffs [B, P], can [B, 2] (steering wheel
        angle, gas), imu [B, 2] (yaw rate, speed), images [B, 3, H, W, 3] uint8 RGB.
        NaN in can/imu is replaced by the predictor's training mean of that feature."""
        past_a, can_a, imu_a, imgs = self._input_arrays(past_coeffs, can, imu, images)
        img_t = torch.from_numpy(imgs).permute(0, 1, 4, 2, 3)  # [B, 3, C, H, W]
        return PredictorInputs(torch.as_tensor(past_a), torch.from_numpy(can_a),
                               torch.from_numpy(imu_a), img_t)

    def _input_arrays(self, past_coeffs: npt.ArrayLike, can: npt.ArrayLike, imu: npt.ArrayLike,
                      images: npt.NDArray[np.uint8]
                      ) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32],
                                 npt.NDArray[np.float32], npt.NDArray[np.uint8]]:
        """What :meth:`inputs` holds, as numpy arrays: past, can and imu float32 (NaN
        imputed), the images resized, [B, 3, H, W, 3] contiguous."""
        bb = self.predictor.backbone
        can_a, imu_a = np.array(can, dtype=np.float32), np.array(imu, dtype=np.float32)  # copies
        for a, norm in ((can_a, bb.norm_can), (imu_a, bb.norm_imu)):
            missing = np.isnan(a)
            if missing.any():
                a[...] = np.where(missing, norm.mean.float().numpy(), a)
        imgs = resize_images(np.asarray(images, dtype=np.uint8), self.spec.image_size)
        return (np.asarray(past_coeffs, dtype=np.float32), can_a, imu_a,
                np.ascontiguousarray(imgs))

    def full_past(self, frame: SensorFrame) -> tuple[FloatArray, FloatArray]:
        """The frame's past trajectory over the whole past window.

        Early in an episode the buffer is shorter than the window the model was trained on
        (training samples always have a full past); the missing part is extrapolated
        backwards at the current speed along the current heading.
        """
        xy, t = frame.past_xy_ego, frame.past_times_s
        if t[0] <= -self.spec.past_s + 1e-6:
            return xy, t
        speed = frame.imu.speed_mps if frame.imu.valid else frame.can.wheel_speed_mps
        speed = speed if math.isfinite(speed) else 0.0
        n_missing = max(1, round((self.spec.past_s + t[0]) / self.spec.step_s))
        t_fill = t[0] - self.spec.step_s * np.arange(n_missing, 0, -1)  # [M], before t[0]
        xy_fill = xy[0] + np.outer(speed * (t_fill - t[0]), [1.0, 0.0])  # [M, 2]
        return np.concatenate([xy_fill, xy]), np.concatenate([t_fill, t])

    def frame_inputs(self, frame: SensorFrame) -> PredictorInputs:
        """Inputs of one online sensor frame (batch of 1)."""
        return self.inputs(*self._frame_parts(frame))

    def _frame_parts(self, frame: SensorFrame) -> tuple[FloatArray, list[list[float]],
                                                        list[list[float]],
                                                        npt.NDArray[np.uint8]]:
        """The arguments of :meth:`inputs` for one online sensor frame."""
        past_xy, past_t = self.full_past(frame)
        past = self._past_projection(past_t) @ past_xy  # [degree + 1, 2]
        past = past.reshape(1, -1)  # [1, P], laid out as past_coefficients'
        can = [[frame.can.steering_wheel_angle_rad, frame.can.gas]]
        imu = [[frame.imu.yaw_rate_radps, frame.imu.speed_mps]]
        w, h = self.spec.image_size
        if frame.images:
            imgs = np.stack([frame.images[c] for c in CAMERAS])[None]
        else:  # no cameras: black frames, which the network has seen as blackouts
            imgs = np.zeros((1, len(CAMERAS), h, w, 3), dtype=np.uint8)
        return past, can, imu, imgs

    def _past_projection(self, past_t: FloatArray) -> FloatArray:
        """[degree + 1, T] least-squares projection onto the past basis at times past_t,
        kept for the next tick: online, the past window has the same times every tick."""
        # The times are ticks minus now in floating point: the same window differs in the
        # last bits from tick to tick, so the key (and the basis) is taken at microseconds.
        t = np.round(np.asarray(past_t, dtype=np.float64), 6)
        key = t.tobytes()
        if self._past_solver is None or self._past_solver[0] != key:
            basis = self.spec.past_basis.matrix(t)  # [T, degree + 1]
            # validates like past_coefficients (enough distinct times, finite)
            past_coefficients(self.spec, np.zeros((1, len(t), 2)), t)
            self._past_solver = (key, np.asarray(np.linalg.pinv(basis), dtype=np.float64))
        return self._past_solver[1]

    # -- experts ----------------------------------------------------------------------------
    def positions(self, coeffs: torch.Tensor) -> torch.Tensor:
        """[..., H, 2] positions at the horizons of future coefficients [..., D]."""
        c = coeffs.reshape(*coeffs.shape[:-1], self.spec.future_degree + 1, 2)
        return torch.einsum("hk,...kd->...hd", self._future_matrix.to(c), c)

    def variational_mean(self, inputs: PredictorInputs) -> torch.Tensor:
        """[B, H, 2] the mixture's mean trajectory."""
        mean, _ = mixture_moments(*self.predictor(inputs))
        return self.positions(mean)

    def odometry(self, speed_mps: npt.ArrayLike, yaw_rate_radps: npt.ArrayLike
                 ) -> FloatArray:
        """[B, H, 2] CTRV positions at the horizons."""
        return ctrv_positions(speed_mps, yaw_rate_radps, self.spec.horizons_s)

    # -- online -----------------------------------------------------------------------------
    def eval(self) -> TrajectoryModel:
        """Evaluation mode for both networks (drops the exported graph, see ``compile``)."""
        self.predictor.eval()
        self.estimator.eval()
        self._online = None
        return self

    def reseed(self, seed: int) -> TrajectoryModel:
        """Seed the generator of the trajectory samples (call once per episode): the same
        seed and frames give the same predictions."""
        self._generator.manual_seed(int(seed))
        return self

    def compile(self) -> TrajectoryModel:
        """Export both networks and the tick's tensor work as one graph for batch-1
        online use, run by ONNX Runtime on one thread (``testbed.predict.runtime``: about
        4x faster than traced TorchScript, 10x than eager; the cost at batch 1 is per-op
        overhead, not arithmetic)."""
        # lazy: ONNX Runtime loads only when a model is compiled for the loop
        from testbed.predict.runtime import OnnxJoint

        self.eval()
        w, h = self.spec.image_size
        example = (torch.zeros(1, self.spec.network.past_dim), torch.zeros(1, 2),
                   torch.zeros(1, 2), torch.zeros(1, len(CAMERAS), 3, h, w, dtype=torch.uint8),
                   torch.zeros(self.spec.samples), torch.zeros(self.spec.samples,
                                                               self.spec.future_dim))
        self._online = OnnxJoint(self._joint().eval(), example, self.spec.to_dict())
        return self

    def _joint(self) -> _Joint:
        return _Joint(self.predictor, self.estimator, self._future_matrix)

    @torch.no_grad()
    def predict(self, frame: SensorFrame, generator: torch.Generator | None = None
                ) -> Prediction:
        """Both experts, the estimator's error curves and the arbiter's choice.

        Call ``eval()`` (done by ``load``) or ``compile()`` first; training mode would give
        dropout-noisy predictions.
        """
        u, eps = self._noise(generator or self._generator)
        if self._online is not None:
            # compiled: numpy in and out of ONNX Runtime, the same arrays as through torch
            past, can, imu, imgs = self._input_arrays(*self._frame_parts(frame))
            mean_xy, samples, est = self._online.run(
                past, can, imu, np.ascontiguousarray(imgs.transpose(0, 1, 4, 2, 3)),
                u.numpy(), eps.numpy())
        else:
            inputs = self.frame_inputs(frame)
            with _native_convolutions():
                out = self._joint()(inputs, u, eps)
            mean_xy, samples, est = (t.numpy() for t in out)
        var_xy = mean_xy[0].astype(np.float64)  # [H, 2]
        speed = frame.imu.speed_mps if frame.imu.valid else frame.can.wheel_speed_mps
        yaw = frame.imu.yaw_rate_radps if frame.imu.valid else 0.0
        speed = speed if math.isfinite(speed) else 0.0
        # as self.odometry; a valid ImuFrame's values are finite (datatypes), so is yaw
        odo_xy = ctrv_arc(np.array([speed]), np.array([yaw]), self._horizons_np)[0]  # [H, 2]
        coeffs = est[0].astype(np.float64)  # [E, 3]
        errors = np.maximum(coeffs @ self._powers, 0.0)  # [E, H]: error_curves, transposed
        choice = choose_from_errors(errors.T, self.spec.threshold_m)
        return Prediction(frame.time_s, self.spec.horizons_s, EXPERTS,
                          np.stack([var_xy, odo_xy]), samples.astype(np.float64), errors,
                          choice.expert_index, choice.uncertain)

    def _noise(self, generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor]:
        """The draws behind one prediction's samples: ``u`` [S] uniform (the components)
        and ``eps`` [S, D] standard normal (see ``_Joint``)."""
        s = self.spec.samples
        return (torch.rand(s, generator=generator),
                torch.randn(s, self.spec.future_dim, generator=generator))

    # -- files ------------------------------------------------------------------------------
    def save(self, path: Path) -> None:
        """Writes the model atomically (temp file, fsync, rename)."""
        path = Path(path)
        payload = {"format": FORMAT, "version": FORMAT_VERSION, "spec": self.spec.to_dict(),
                   "predictor_children": [str(c) for c in
                                          self.predictor.backbone.config.children],
                   "predictor": self.predictor.state_dict(),
                   "estimator": self.estimator.state_dict(), "meta": self.meta}
        with atomic_path(path) as tmp:
            torch.save(payload, tmp)

    @classmethod
    def load(cls, path: Path) -> TrajectoryModel:
        """Reads a model file. Raises InputError naming the file for anything wrong."""
        path = Path(path)
        if not path.is_file():
            raise InputError(str(path), "", "model file not found")
        try:
            with warnings.catch_warnings():  # torch's notes on foreign pickles: see below
                warnings.simplefilter("ignore")
                payload = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as err:  # torch raises many kinds for a corrupt or foreign file
            raise InputError(str(path), "", _unreadable(err)) from None
        if not isinstance(payload, dict) or payload.get("format") != FORMAT:
            raise InputError(str(path), "format", f"not a {FORMAT} file")
        if payload.get("version") != FORMAT_VERSION:
            raise InputError(str(path), "version", f"model format version "
                                                   f"{payload.get('version')!r}; this testbed "
                                                   f"reads version {FORMAT_VERSION}")
        try:
            spec = ModelSpec.from_dict(payload["spec"])
            children = tuple(Child(c) for c in payload["predictor_children"])
            model = cls(spec, children, payload.get("meta", {}))
            model.predictor.load_state_dict(payload["predictor"])
            model.estimator.load_state_dict(payload["estimator"])
        except (KeyError, TypeError, ValueError, RuntimeError) as err:
            raise InputError(str(path), "", f"model file does not match its spec: "
                                            f"{_first_line(err)}") from None
        return model.eval()


def _unreadable(err: Exception) -> str:
    """Why torch could not read a file as a model, in the user's words. torch's advice for
    a pickle of other objects (to load it with ``weights_only=False``, which would run the
    code it carries) is not passed on: such a file is not a testbed model."""
    text = str(err)
    if isinstance(err, pickle.UnpicklingError) or "weights_only" in text:
        return ("not a testbed model file: not tensors torch reads safely (random bytes, or "
                "a pickle of other Python objects; nothing in it was loaded or run)")
    if not text.strip() or isinstance(err, EOFError):
        return "not a testbed model file (empty or cut short)"
    return f"not a testbed model file ({type(err).__name__}: {_first_line(err)})"
