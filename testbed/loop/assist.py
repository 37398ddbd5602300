"""The co-pilot of an episode, built from its setup: which predictor, which settings.

``assisted`` mode runs ``testbed.control.copilot.ParallelAutonomy`` with:
- the predictor: the trained ``testbed.predict.model.TrajectoryModel`` when a model file
  is given (``assistance.model`` in the scenario, or ``testbed run --model``), else the
  odometry (CTRV) stand-in ``testbed.predict.odometry.OdometryPredictor``; the summary's
  ``predictor`` says which; each has its own gate (``MODEL_GATE``, ``DEFAULT_GATE`` in
  ``testbed.control.gate``), the scenario's ``assistance`` thresholds override either;
- the MPC without a wall-clock deadline unless ``assistance.mpc_deadline_s`` sets one: a
  deadline makes the outcome depend on the machine's load, and summaries and logs must be
  identical for the same scenario and seed. Solve times go to timing.json instead.
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from testbed.control.base import CoPilot, PassThrough
from testbed.control.corridor import Corridor
from testbed.control.gate import MODEL_GATE, MODEL_GATE_TUNED_FOR, with_onset
from testbed.errors import InputError
from testbed.loop.setup import EpisodeSetup
from testbed.predict.base import ModelPredictor
from testbed.predict.odometry import OdometryPredictor
from testbed.scenario import GATE_SETTINGS, AssistanceConfig, Mode

if TYPE_CHECKING:
    from testbed.control.copilot import CoPilotConfig


def model_path(setup: EpisodeSetup) -> Path | None:
    """The predictor model file of the episode (resolved), or None for the stand-in."""
    if setup.model is not None:
        return setup.model
    m = setup.scenario.assistance.model
    return None if m is None else (setup.scenario.base_dir / m).resolve()


def untuned_gate_note(path: Path) -> str | None:
    """A line telling the user that model file ``path`` is not the model whose gate was
    tuned (``MODEL_GATE``, see ``MODEL_GATE_TUNED_FOR``), or None when it is: the gate's
    settings that a scenario's ``assistance`` leaves unset come from that tuning all the
    same, and a retrained model's nuisance and prevented rates can differ a lot."""
    if hashlib.sha256(path.read_bytes()).hexdigest() == MODEL_GATE_TUNED_FOR:
        return None
    return (f"note: {path.name} is not the model the co-pilot's gate was tuned for (the "
            "shipped results/models/default.pt); tune one for it with `testbed tune-gate "
            "... --model` and set the result in the scenarios' assistance settings")


def check_model(path: Path, option: str, source: str = "") -> None:
    """Load the model file ``path`` once to check it, before anything runs or is written;
    an InputError names ``option`` (the ``--model`` option, or the key of file ``source``
    that set it) and says what is wrong with the file."""
    # lazy: torch loads only when a model is given
    from testbed.predict.model import TrajectoryModel

    where = (source, option) if source else (option, "")
    if not path.is_file():
        raise InputError(*where, f"model file not found: {path}")
    try:
        TrajectoryModel.load(path)
    except InputError as exc:
        raise InputError(*where, f"{path}: {exc.message}") from None


def say_untuned_gate(path: Path | None) -> None:
    """Print :func:`untuned_gate_note` of model file ``path`` to stderr, if there is one
    (nothing for None, the odometry stand-in)."""
    note = untuned_gate_note(path) if path is not None else None
    if note:
        print(note, file=sys.stderr)


def copilot_config(assistance: AssistanceConfig, tick_s: float, trained: bool = False
                   ) -> CoPilotConfig:
    """The ``CoPilotConfig`` of the scenario's assistance settings; ``trained``: for the
    trained predictor, whose gate (``testbed.control.gate.MODEL_GATE``) was tuned for it."""
    # lazy: casadi (testbed.control.copilot) stays out of driver-only episodes
    from testbed.control.copilot import DEFAULT_COPILOT

    cfg = DEFAULT_COPILOT
    changes = {f: getattr(assistance, f) for f in GATE_SETTINGS
               if getattr(assistance, f) is not None}
    gate = with_onset(MODEL_GATE if trained else cfg.gate, **changes)
    mpc = dataclasses.replace(cfg.mpc, deadline_s=assistance.mpc_deadline_s)
    return dataclasses.replace(cfg, gate=gate, mpc=mpc, tick_s=tick_s)


def make_copilot(setup: EpisodeSetup) -> CoPilot:
    """The co-pilot of ``setup.mode``: pass-through (driver-only) or parallel autonomy."""
    if setup.mode is Mode.DRIVER_ONLY:
        return PassThrough()
    # lazy: casadi (testbed.control.copilot) stays out of driver-only episodes
    from testbed.control.copilot import ParallelAutonomy

    path = model_path(setup)
    cfg = copilot_config(setup.scenario.assistance, setup.scenario.step_s,
                         trained=path is not None)
    if path is None:
        return ParallelAutonomy(config=cfg, corridor=Corridor.from_route(setup.route),
                                predictor=OdometryPredictor(), predictor_label="odometry-ctrv")
    # lazy: torch loads only for a trained model
    from testbed.predict.model import TrajectoryModel, use_threads

    # One intra-op thread: batch-1 inference gains nothing from more, and battery workers
    # run one episode per core (two threads each would fight over the cores).
    use_threads(1)
    # InputError naming the file when it is bad; on ONNX Runtime for batch-1 speed (the
    # export is cached across episodes); seeded per episode
    model = TrajectoryModel.load(path).compile().reseed(setup.seed)
    digest = hashlib.sha256(path.read_bytes()).hexdigest()[:12]
    return ParallelAutonomy(config=cfg, corridor=Corridor.from_route(setup.route),
                            predictor=ModelPredictor(model),
                            predictor_label=f"model:{path.name}:{digest}")

