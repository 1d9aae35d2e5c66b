"""What katanad refuses in a KNI configuration beyond what KNI itself would misread
(``config_file``): a file that is no configuration, and values no Katana 450 can have.

**The file.** ``read_config_file`` reads only a regular file of at most ``MAX_CONFIG_BYTES``: a
FIFO with no writer would block the reader for ever, ``/dev/zero`` never ends, and a 54 MB file
took 40 s to be found wanting (issue 27).

**The plausibility band.** KNI takes any number the file holds. A value no Katana 450 can have
(a unit slip, a typo, an edit gone wrong: ``segment1 = "1e300"``, ``angleRange = "0"``,
``encodersPerCycle = "1"``) went through and failed late, as an overflow, a singular fit, or an
arm counted wrongly (issue 27). So the file must describe a real 6M90A/B: the stock values
(``drivers/katana/encoding.py``, ``protocols/katana450/README.md``'s table, ``katana450.cfg``)
give or take what a real arm can differ by (``JointBand``, ``PlausibleBand``). What katanad
writes into the file (joint zeros, ``segment1..3``) comes from its model, whose own band
(``katanad.kinematics.model``: +-10 mm, +-5 deg from nominal) keeps it inside this one.
``encoderOffset`` has no band: it only names the stop's count, and any count does that as long
as the joint's range fits KNI's 16-bit positions (``config_file`` checks it).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType

from ..files import FileRefusedError, read_bounded
from ..katana import encoding
from .errors import KniConfigError

#: The largest configuration file read: a Neuronics file is about 15 kB, katanad's stock one
#: 11 kB.
MAX_CONFIG_BYTES = 1 << 20
DIRECTION_NAMES = {1: "DIR_POSITIVE", -1: "DIR_NEGATIVE"}


def read_config_file(path: str | os.PathLike[str], where: str | None = None) -> bytes:
    """The bytes of the configuration file ``path``, read bounded; a missing file, a symlink
    loop, a directory, a FIFO, a device or a file over ``MAX_CONFIG_BYTES`` is a
    ``KniConfigError`` naming ``where`` (default: the path), at once."""
    try:
        return read_bounded(path, MAX_CONFIG_BYTES, "a KNI configuration file")
    except FileRefusedError as exc:
        raise KniConfigError(where or str(path), f"the KNI configuration: {exc}") from None


@dataclass(frozen=True)
class JointBand:
    """What one joint's ``[INIT]`` may hold."""

    #: The motor's encoder and gear ratio: fixed by the hardware, no calibration changes it.
    encoders_per_cycle: int
    #: How the motor is mounted: fixed by the hardware too.
    rotation_direction: int
    #: The joint's KNI angle at its stop (its zero, as KNI counts it). A katanad write-back
    #: moves it by the joint-zero error its model band allows (5 deg from where the file had
    #: it); 10 deg leaves as much again for a file an earlier recalibration moved. A real joint
    #: zero is off by tenths of a degree (the paper's Table 2).
    angle_offset_deg: float
    #: KNI's range runs from the stop calibration finds (``encoderOffset``) to the other one
    #: (the sign says which way): the joint's mechanics, as fixed as its gears. 5 deg allows for
    #: stops a little off; a narrower range to keep an arm clear of its surroundings belongs in
    #: the plan (``poses.joint_margin_deg``), not in the limits calibration and every move use.
    angle_range_deg: float
    angle_offset_band_deg: float = 10.0
    angle_range_band_deg: float = 5.0


@dataclass(frozen=True)
class PlausibleBand:
    """What a Katana 450's configuration may hold, joints 1-5 and the segment lengths."""

    joints: Mapping[int, JointBand]
    #: segment1..3, katanad's a2, a3, d5: the 6M90A/B's link lengths, give or take katanad's
    #: model band for lengths, 10 mm (a real arm's are off by hundredths of a millimetre).
    segments_mm: tuple[float, float, float]
    segment_band_mm: float = 10.0
    #: segment4, the tool length KNI's own kinematics reaches to (150.5 mm with the stock
    #: gripper): a lab's own tool may differ, and katanad does not use it (its tool point is
    #: its model's d6), so only a length a 0.5 kg-payload arm can carry at its wrist.
    segment4_max_mm: float = 500.0


PLAUSIBLE = PlausibleBand(
    joints=MappingProxyType(
        {
            joint: JointBand(
                encoders_per_cycle=int(encoding.ENCODERS_PER_CYCLE[joint - 1]),
                rotation_direction=int(encoding.ROTATION_DIRECTION[joint - 1]),
                angle_offset_deg=float(encoding.ANGLE_OFFSET_DEG[joint - 1]),
                angle_range_deg=float(encoding.ANGLE_RANGE_DEG[joint - 1]),
            )
            for joint in range(1, 6)
        }
    ),
    segments_mm=(190.0, 139.0, 147.3),
)


def _number(value: float) -> str:
    return f"{value:.9g}"


def _clip(text: str, limit: int = 40) -> str:
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _outside(shown: str, value: float, stock: float, band: float, unit: str, what: str) -> str:
    if abs(value - stock) <= band:
        return ""
    return (
        f'"{_clip(shown)}" {unit}: {what} {_number(stock)} +- {_number(band)} {unit} '
        "(katanad's plausibility band)"
    )


def joint_problem(joint: int, key: str, value: float, shown: str) -> str:
    """What no Katana 450 can have in joint ``joint``'s ``[INIT]`` ``key`` = ``value`` (read
    from the text ``shown``); "" if it can."""
    band = PLAUSIBLE.joints[joint]
    arm = f"a Katana 450's joint {joint}"
    fixed = "which no calibration changes"
    if key == "encodersPerCycle" and value != band.encoders_per_cycle:
        return (
            f"{value:.0f} encoders per cycle: {arm} has {band.encoders_per_cycle} (its encoder "
            f"and gear ratio, {fixed})"
        )
    if key == "rotationDirection" and value != band.rotation_direction:
        stock = DIRECTION_NAMES[band.rotation_direction]
        return f'"{shown}": {arm} is {stock} (how its motor is mounted, {fixed})'
    if key == "angleOffset":
        what = f"{arm}'s KNI angle at its stop (its zero, however recalibrated) is"
        return _outside(
            shown, value, band.angle_offset_deg, band.angle_offset_band_deg, "deg", what
        )
    if key == "angleRange":
        what = f"{arm} turns from stop to stop over"
        return _outside(shown, value, band.angle_range_deg, band.angle_range_band_deg, "deg", what)
    return ""


def segment_problem(segment: int, value: float, shown: str) -> str:
    """What is wrong with ``segment<segment>`` = ``value``: not a length, or none a Katana 450
    can have; "" if nothing is."""
    if value <= 0:
        return f'"{_clip(shown)}": a segment length must be positive'
    if segment <= len(PLAUSIBLE.segments_mm):
        stock = PLAUSIBLE.segments_mm[segment - 1]
        what = f"a Katana 450's segment{segment} is"
        return _outside(shown, value, stock, PLAUSIBLE.segment_band_mm, "mm", what)
    if value > PLAUSIBLE.segment4_max_mm:
        return (
            f'"{_clip(shown)}" mm: a Katana 450 carries no tool longer than '
            f"{_number(PLAUSIBLE.segment4_max_mm)} mm (katanad's plausibility band; the stock "
            "gripper's is 150.5 mm)"
        )
    return ""
