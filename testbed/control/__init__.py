"""The co-pilot: risk monitor, gate, CasADi MPC and fallbacks.

The only package of the testbed that imports casadi (``control.mpc``).
"""

from testbed.control.copilot import (
    DEFAULT_COPILOT,
    CoPilotConfig,
    ParallelAutonomy,
    Reference,
    inputs_from_path,
    magnitude,
)
from testbed.control.corridor import Corridor
from testbed.control.fallback import (
    DEFAULT_FALLBACK,
    FallbackConfig,
    accel_bounds,
    brake_in_lane,
    within_bounds,
)
from testbed.control.gate import DEFAULT_GATE, Gate, GateConfig
from testbed.control.motion import (
    ConstantTurnRate,
    ConstantVelocity,
    OdometryPredictor,
    UserForecast,
    UserMotion,
    ctrv_xy,
)
from testbed.control.mpc import (
    DEFAULT_MPC,
    FATROP_WARM,
    IPOPT_COLD,
    IPOPT_WARM,
    QP_OSQP,
    QP_PIQP,
    QP_PIQP_RTI,
    QP_QRQP,
    Mpc,
    MpcConfig,
    MpcSolution,
    SolverConfig,
)
from testbed.control.risk import DEFAULT_RISK, RiskConfig, RiskMonitor

__all__ = [
    "DEFAULT_COPILOT",
    "DEFAULT_FALLBACK",
    "DEFAULT_GATE",
    "DEFAULT_MPC",
    "DEFAULT_RISK",
    "FATROP_WARM",
    "IPOPT_COLD",
    "IPOPT_WARM",
    "QP_OSQP",
    "QP_PIQP",
    "QP_PIQP_RTI",
    "QP_QRQP",
    "CoPilotConfig",
    "ConstantTurnRate",
    "ConstantVelocity",
    "Corridor",
    "FallbackConfig",
    "Gate",
    "GateConfig",
    "Mpc",
    "MpcConfig",
    "MpcSolution",
    "OdometryPredictor",
    "ParallelAutonomy",
    "Reference",
    "RiskConfig",
    "RiskMonitor",
    "SolverConfig",
    "UserForecast",
    "UserMotion",
    "accel_bounds",
    "brake_in_lane",
    "ctrv_xy",
    "inputs_from_path",
    "magnitude",
    "within_bounds",
]
