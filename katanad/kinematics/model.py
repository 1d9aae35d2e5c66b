"""The Katana 450 kinematic model of the paper's Table 1 (docs/ARCHITECTURE.md §2).

Parameters are one flat vector of 23 values in the order of ``PARAMETER_NAMES``, angles in degrees
and lengths in mm, exactly as the paper's Tables 2 and 3 write them. ``thetaN`` is the joint's zero
offset, added to the commanded joint angle; every other entry is the parameter's absolute value.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Link:
    """One link transform from frame i-1 to frame i and where its parameters sit in the vector."""

    joint: int  # 1..6; joint 6 is inactive (theta6 = 0)
    alpha: int  # index of alpha_{i-1}
    a: int  # index of a_{i-1}
    theta: int | None  # index of the theta_i zero offset (None for the inactive joint 6)
    d: int | None  # index of d_i: modified DH, Rx(alpha) Tx(a) Rz(theta) Tz(d)
    beta: int | None  # index of beta_{i-1}: Hayati, Rx(alpha) Ry(beta) Tx(a) Rz(theta)


PARAMETER_NAMES: tuple[str, ...] = (
    "alpha0", "a0", "theta1", "d1",
    "alpha1", "a1", "theta2", "d2",
    "alpha2", "a2", "theta3", "beta2",
    "alpha3", "a3", "theta4", "beta3",
    "alpha4", "a4", "theta5", "d5",
    "alpha5", "a5", "d6",
)  # fmt: skip
N_PARAMETERS = len(PARAMETER_NAMES)
INDEX = {name: i for i, name in enumerate(PARAMETER_NAMES)}

#: Modified DH for joints 1, 2, 5, 6 (d given, no beta); Hayati for 3, 4 (beta given, no d).
LINKS: tuple[Link, ...] = (
    Link(1, INDEX["alpha0"], INDEX["a0"], INDEX["theta1"], INDEX["d1"], None),
    Link(2, INDEX["alpha1"], INDEX["a1"], INDEX["theta2"], INDEX["d2"], None),
    Link(3, INDEX["alpha2"], INDEX["a2"], INDEX["theta3"], None, INDEX["beta2"]),
    Link(4, INDEX["alpha3"], INDEX["a3"], INDEX["theta4"], None, INDEX["beta3"]),
    Link(5, INDEX["alpha4"], INDEX["a4"], INDEX["theta5"], INDEX["d5"], None),
    Link(6, INDEX["alpha5"], INDEX["a5"], None, INDEX["d6"], None),
)

#: True where the parameter is an angle (degrees), False where it is a length (mm).
IS_ANGLE: NDArray[np.bool_] = np.array(
    [name.startswith(("alpha", "theta", "beta")) for name in PARAMETER_NAMES]
)

_NOMINAL_BY_NAME = {
    "alpha1": 90.0,
    "a2": 190.0,
    "a3": 139.0,
    "alpha4": -90.0,
    "d5": 147.3,
    "alpha5": 90.0,
    "d6": 200.0,
}
NOMINAL: FloatArray = np.array([_NOMINAL_BY_NAME.get(name, 0.0) for name in PARAMETER_NAMES])
NOMINAL.setflags(write=False)

#: The plausibility band: how far from nominal a parameter given to an arm may lie, lengths
#: +-10 mm and angles +-5 deg. A real Katana 450's errors are hundredths of a millimetre and at
#: most about a tenth of a degree (Table 2); a value beyond the band is a unit slip, a typo or a
#: calibration gone wrong, and the arm would move by it. Nothing outside it is written to an arm.
PLAUSIBLE_LENGTH_MM = 10.0
PLAUSIBLE_ANGLE_DEG = 5.0
PLAUSIBLE_DEVIATION: FloatArray = np.where(IS_ANGLE, PLAUSIBLE_ANGLE_DEG, PLAUSIBLE_LENGTH_MM)
PLAUSIBLE_DEVIATION.setflags(write=False)

#: The paper's default calibrated set (its 17 parameters).
PAPER_PARAMETERS: tuple[str, ...] = (
    "alpha0", "theta1", "alpha1", "theta2", "alpha2", "a2", "theta3", "beta2",
    "alpha3", "a3", "theta4", "beta3", "alpha4", "theta5", "d5", "alpha5", "d6",
)  # fmt: skip

N_JOINTS = 5
# Joint limits are the arm's, never Table 1's: Table 1's theta column gives each joint's span (the
# datasheet's 339/132/245/224/336 deg) laid about zero, not where the arm's ranges lie in these
# angles. Every function that needs them takes them: ``limits_deg`` (5, 2), rows joints 1..5,
# columns (lower, upper), from ``Arm.joint_limits_deg`` or, with no arm, the stock Katana 450's
# (``katanad.arm.coding.STOCK_LIMITS_DEG``).

#: Paper's Table 2 (standard identification): the errors of a real Katana 450. The emulator and
#: the paper reproduction use it as the "true" arm.
PAPER_TABLE2: Mapping[str, float] = {
    "alpha0": 0.0,
    "theta1": -0.061,
    "alpha1": 89.92,
    "theta2": 0.0232,
    "alpha2": 0.003,
    "a2": 190.003,
    "theta3": -0.057,
    "beta2": 0.0021,
    "alpha3": 0.007,
    "a3": 139.01,
    "theta4": 0.0641,
    "beta3": 0.0013,
    "alpha4": -90.01,
    "theta5": -0.121,
    "d5": 147.302,
    "alpha5": 90.03,
    "d6": 200.001,
}


#: The joints' effects beyond geometry a model may carry besides its 23 parameters, one flat
#: vector of 10 in this order: each joint's compliance (deg per N·m of gravity torque: how far
#: it gives way) and backlash (deg, the full play of its gear train). All zero: a geometric
#: model, which is what the paper's method identifies and what a model without them means.
COMPLIANCE_NAMES: tuple[str, ...] = tuple(f"compliance{j}" for j in range(1, N_JOINTS + 1))
BACKLASH_NAMES: tuple[str, ...] = tuple(f"backlash{j}" for j in range(1, N_JOINTS + 1))
EFFECT_NAMES: tuple[str, ...] = COMPLIANCE_NAMES + BACKLASH_NAMES
N_EFFECTS = len(EFFECT_NAMES)
NO_EFFECTS: FloatArray = np.zeros(N_EFFECTS)
NO_EFFECTS.setflags(write=False)

#: The plausibility band of the joint effects: a compliance within +-0.1 deg per N·m (the
#: Katana 450's joints carry at most a few N·m: a few tenths of a degree) and a backlash within
#: -0.1 .. 1 deg (a play of hundredths of a degree, identified with its noise; a negative one
#: beyond the noise, or a whole degree, is a calibration gone wrong). Nothing outside is written.
PLAUSIBLE_COMPLIANCE = 0.1
PLAUSIBLE_BACKLASH = (-0.1, 1.0)


def effects_to_mapping(effects: FloatArray) -> dict[str, float]:
    """The joint-effect vector as ``{name: value}`` in ``EFFECT_NAMES`` order."""
    return {name: float(v) for name, v in zip(EFFECT_NAMES, effects, strict=True)}


def implausible_effects(effects: FloatArray) -> list[int]:
    """Positions of the joint effects outside their plausibility band (a NaN is outside too)."""
    e = np.asarray(effects, dtype=float)
    compliance_ok = np.abs(e[:N_JOINTS]) <= PLAUSIBLE_COMPLIANCE
    low, high = PLAUSIBLE_BACKLASH
    backlash_ok = (e[N_JOINTS:] >= low) & (e[N_JOINTS:] <= high)
    return [int(i) for i in np.flatnonzero(~np.concatenate([compliance_ok, backlash_ok]))]


@dataclass(frozen=True)
class ArmModel:
    """A whole model of an arm: the 23 kinematic parameters and the 10 joint effects (all zero:
    a geometric model). What a campaign reads from an arm, writes into it and commands it with."""

    params: FloatArray  # (23,)
    effects: FloatArray = field(default_factory=lambda: NO_EFFECTS)  # (10,)

    @property
    def geometric(self) -> bool:
        return not bool(np.any(self.effects))


class ParameterError(ValueError):
    """A parameter set that does not name the model's parameters correctly."""


def parameters_from_mapping(values: Mapping[str, float], base: FloatArray = NOMINAL) -> FloatArray:
    """A full parameter vector: ``base`` with the named entries replaced.

    Unknown names are an error, so a typo in a file never silently leaves a parameter at nominal.
    """
    unknown = sorted(set(values) - set(PARAMETER_NAMES))
    if unknown:
        raise ParameterError(f"unknown parameter name(s): {', '.join(unknown)}")
    out = np.array(base, dtype=float)
    for name, value in values.items():
        out[INDEX[name]] = float(value)
    return out


def parameters_to_mapping(params: FloatArray) -> dict[str, float]:
    """The parameter vector as ``{name: value}`` in the model's order."""
    return {name: float(v) for name, v in zip(PARAMETER_NAMES, params, strict=True)}


def indices_of(names: tuple[str, ...] | list[str]) -> NDArray[np.intp]:
    """Positions of the named parameters in the vector (an error names any unknown one)."""
    unknown = [n for n in names if n not in INDEX]
    if unknown:
        raise ParameterError(f"unknown parameter name(s): {', '.join(unknown)}")
    return np.array([INDEX[n] for n in names], dtype=np.intp)


def within_limits(
    q_deg: FloatArray, limits_deg: FloatArray, margin_deg: float = 0.0
) -> NDArray[np.bool_]:
    """Per configuration (rows of ``q_deg``), whether all five joints are inside ``limits_deg``
    (5, 2) less ``margin_deg``."""
    q = np.atleast_2d(q_deg)
    limits = np.asarray(limits_deg, dtype=float)
    lower = limits[:, 0] + margin_deg
    upper = limits[:, 1] - margin_deg
    ok: NDArray[np.bool_] = np.all((q >= lower) & (q <= upper), axis=-1)
    return ok


def outside_band(params: FloatArray) -> list[int]:
    """Positions of the parameters further from nominal than the plausibility band allows
    (a NaN is outside too)."""
    deviation = np.abs(np.asarray(params, dtype=float) - NOMINAL)
    return [int(i) for i in np.flatnonzero(~(deviation <= PLAUSIBLE_DEVIATION))]
