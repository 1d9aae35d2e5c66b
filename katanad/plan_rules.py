"""The rules a plan's keys obey together (``katanad.plan`` checks each key alone), and the
network rule for every configuration that names a bus."""

from __future__ import annotations

from typing import TYPE_CHECKING

from katanad.errors import InputError
from katanad.kinematics.gravity import gravity_direction

if TYPE_CHECKING:
    from katanad.plan import BusPlan, Plan


def check_bus(bus: BusPlan, where: str) -> None:
    """The network rule, for every config that names a bus."""
    if bus.kind == "can" and bus.interface == "udp_multicast":
        raise InputError(
            f"{where}: bus.interface: udp_multicast leaves this machine; use socketcand or virtual"
        )
    if bus.kind == "kni" and not bus.config:
        raise InputError(
            f"{where}: bus.config: expected the arm's KNI configuration file when bus.kind is "
            "kni (its encoder mapping is what turns counts into angles), got null"
        )
    if bus.kind == "kni" and not (bus.host or bus.device):
        raise InputError(
            f"{where}: bus.host: expected the controller's address (or bus.device for a serial "
            "line) when bus.kind is kni, got null"
        )


def cross_checks(plan: Plan, where: str) -> None:
    """The rules between a plan's keys, which no key's own check can see; InputError naming
    the key otherwise."""
    poses, sampling = plan.poses, plan.sampling
    if poses.generator == "list" and not poses.file:
        raise InputError(
            f"{where}: poses.file: expected a CSV path when poses.generator is list, got null"
        )
    if poses.generator == "optimal" and poses.candidates < 2 * poses.count:
        raise InputError(
            f"{where}: poses.candidates: expected at least twice poses.count "
            f"({2 * poses.count}) when poses.generator is optimal, got {poses.candidates}"
        )
    motion = plan.motion
    if motion.final_approach == "unidirectional" and (
        motion.final_approach_deg >= poses.joint_margin_deg
    ):
        raise InputError(
            f"{where}: motion.final_approach_deg: expected less than poses.joint_margin_deg "
            f"({poses.joint_margin_deg}) so the lead-in stays inside the joint limits, got "
            f"{motion.final_approach_deg}"
        )
    if sampling.min_frames > sampling.frames:
        raise InputError(
            f"{where}: sampling.min_frames: expected at most sampling.frames ({sampling.frames}), "
            f"got {sampling.min_frames}"
        )
    if not 0.0 <= plan.calibration.holdout < 0.9:
        raise InputError(
            f"{where}: calibration.holdout: expected a fraction in [0, 0.9), got {plan.calibration.holdout}"
        )
    try:
        gravity_direction(plan.calibration.gravity, "calibration.gravity")
    except ValueError as exc:
        raise InputError(f"{where}: {exc}") from None
    check_bus(plan.bus, where)
