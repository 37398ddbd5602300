"""Synthetic human drivers and their profiles."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from testbed.drivers.human import HumanDriver
from testbed.drivers.profiles import PROFILES, DriverParams
from testbed.registry import Registry
from testbed.sim.route import EgoRoute

DriverFactory = Callable[[DriverParams, EgoRoute, np.random.Generator, float], HumanDriver]

#: Driver models by name. A profile (parameters) runs on a model; users may register
#: their own model with the same ``act(world) -> DriverInput`` verb.
MODELS: Registry[DriverFactory] = Registry("driver model")
MODELS.register("human", HumanDriver)

__all__ = ["MODELS", "PROFILES", "DriverParams", "HumanDriver"]
