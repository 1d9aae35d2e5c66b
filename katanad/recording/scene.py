"""What a viewer is shown of a campaign (issue 26), derived from what the campaign records: the
one owner of "the URDF now" and "the residual scene now", so that the recording and the live view
(which forwards what is recorded, ``katanad.live.view``) show the same, and replaying a campaign's
MCAP looks like watching it live.

- ``/robot_description`` (``katanad.RobotDescription``): at every ``/arm/parameters`` (read at
  the start, written, put back), the URDF of the model the arm now holds, as ``katanad urdf``
  writes it (``katanad.arm.ros_joints.arm_urdf``).
- ``/campaign/residuals`` (``foxglove.SceneUpdate``, ``payloads.residual_scene``): at every
  ``/campaign/poses`` an update adding that pose's marker against the model the arm holds
  (``before``); at ``/calibration/result`` every measured pose's marker against the calibrated
  model (``after``), as one whole scene. A model read while poses are known (a resumed
  campaign's first read, with the poses of its earlier segments) gives every marker anew too, so
  each segment replays on its own.
- ``/campaign/residual_mm`` (``katanad.Residuals``): with each of those, every measured pose's
  residual (mm) by pose index, for the layout's plot.
- ``/arm/frames`` (``foxglove.FrameTransforms``): at every recorded joint state (a measured pose,
  a verification or ISO 9283 target, ``JOINT_TOPICS``) and at every model change, the URDF's link
  chain (``katanad.interchange.urdf.chain_frames``) from the model the arm holds, so a replay
  poses the URDF where the arm stood. (The live view's ``/tf`` carries the same chain, and
  follows the arm during moves too.)

Geometric predictions (``forward_kinematics`` of the 23 parameters), as the URDF is geometric.
The cost per pose is one pose's forward kinematics and one marker; every pose's only when the
model changes. A failure here is logged once and shows nothing: it never costs a campaign a pose.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from katanad import payloads
from katanad.arm.ros_joints import arm_ros_joints, arm_urdf
from katanad.interchange.urdf import chain_frames, joint_origins
from katanad.kinematics.forward import forward_kinematics
from katanad.kinematics.model import NOMINAL, FloatArray, parameters_from_mapping

if TYPE_CHECKING:
    from katanad.plan import Plan
    from katanad.recording.pose_record import PoseRecord

log = logging.getLogger(__name__)

#: What ``CampaignScene.shown`` returns: (topic, message) pairs.
Shown = list[tuple[str, payloads.Payload]]
#: Recorded topics whose messages carry the arm's joint angles (``q_deg``).
JOINT_TOPICS = ("/katana/joints", "/campaign/verification", "/iso9283/attained")
ARM_FRAMES = "/arm/frames"


def kni_config_of(plan: Plan) -> Path | None:
    """The KNI configuration of the arm ``plan`` drives (None: the stock mapping, which a CANopen
    arm has): the joint convention of its URDF."""
    return Path(plan.bus.config) if plan.bus.kind == "kni" and plan.bus.config else None


def viewer_source(plan: Plan) -> str:
    """Who a viewer is told the campaign's messages come from."""
    return f"katanad {plan.robot}"


def robot_description(
    source: str, action: str, params: FloatArray, kni_config: Path | None, what: str = ""
) -> payloads.Payload:
    """``katanad.RobotDescription`` of the model ``params`` the arm holds after ``action`` (read,
    write, restore; ``what`` says more): its URDF, as ``katanad urdf`` writes it."""
    said = f"{source}: the model {what or action}"
    return payloads.robot_description(arm_urdf(params, said, kni_config), said)


class CampaignScene:
    """Derives the viewer's messages from a campaign's recorded ones (``shown``). ``poses``: the
    poses earlier segments of a resumed campaign measured."""

    def __init__(
        self,
        source: str = "katanad",
        kni_config: Path | None = None,
        poses: Iterable[PoseRecord] = (),
    ) -> None:
        self._source = source
        self._kni_config = kni_config
        self._joints = arm_ros_joints(kni_config)
        self._held: FloatArray = NOMINAL.copy()  # until the first /arm/parameters
        self._origins = joint_origins(self._held, self._joints)
        self._standing: FloatArray | None = None  # the joints last recorded
        self._calibrated: FloatArray | None = None
        self._q: dict[int, FloatArray] = {}
        self._measured: dict[int, FloatArray] = {}
        #: by the model the markers are drawn for, and the residual (mm) to each
        self._predicted: dict[int, FloatArray] = {}
        self._residual: dict[int, float] = {}
        for record in poses:
            self._q[record.pose_index] = np.array(record.q_deg, dtype=float)
            self._measured[record.pose_index] = np.array(record.position_mm, dtype=float)
        self._predict(sorted(self._measured))
        self._drawn = False  # whether this scene has drawn a marker yet
        self._failed = False

    @classmethod
    def of(cls, plan: Plan, poses: Iterable[PoseRecord] = ()) -> CampaignScene:
        """The scene of ``plan``'s campaign, as its live view names it."""
        return cls(viewer_source(plan), kni_config_of(plan), poses)

    def shown(self, topic: str, message: Mapping[str, Any]) -> Shown:
        """What recording ``message`` on ``topic`` shows a viewer (often nothing)."""
        try:
            return self._derive(topic, message)
        except Exception:  # a viewer's aid never stops a campaign
            if not self._failed:
                self._failed = True
                log.exception("recording: %s shown to no viewer (later ones may be)", topic)
            return []

    def _derive(self, topic: str, message: Mapping[str, Any]) -> Shown:
        if topic in JOINT_TOPICS:
            self._standing = np.array(message["q_deg"], dtype=float)
            return self._frames()
        if topic == "/arm/parameters":
            self._held = parameters_from_mapping(message["parameters"])
            self._origins = joint_origins(self._held, self._joints)
            action = str(message["action"])
            description = robot_description(self._source, action, self._held, self._kni_config)
            shown: Shown = [("/robot_description", description), *self._frames()]
            if self._calibrated is None and self._measured:  # drawn against the held model
                shown += self._every_marker()
            return shown
        if topic == "/campaign/poses":
            index = int(message["pose_index"])
            self._q[index] = np.array(message["q_deg"], dtype=float)
            self._measured[index] = np.array(message["position_mm"], dtype=float)
            self._predict([index])
            return self._markers([index])
        if topic == "/calibration/result":
            self._calibrated = parameters_from_mapping(message["parameters"])
            return self._every_marker()
        return []

    def _frames(self) -> Shown:
        """The link chain at the joints last recorded, from the model held (none before)."""
        if self._standing is None:
            return []
        chain = chain_frames(self._origins, self._joints, self._standing)
        return [(ARM_FRAMES, payloads.frame_transforms(chain))]

    def _every_marker(self) -> Shown:
        """Every pose's marker anew, against the model they are now drawn for."""
        indices = sorted(self._measured)
        self._predict(indices)
        return self._markers(indices, anew=True)

    def _predict(self, indices: list[int]) -> None:
        """Where the model the markers are drawn for puts the tool of ``indices``."""
        if not indices:
            return
        model = self._held if self._calibrated is None else self._calibrated
        predicted = forward_kinematics(np.array([self._q[i] for i in indices]), model).position
        for index, point in zip(indices, predicted, strict=True):
            self._predicted[index] = point
            self._residual[index] = float(np.linalg.norm(point - self._measured[index]))

    def _markers(self, indices: list[int], anew: bool = False) -> Shown:
        """A scene update with the markers of ``indices`` (``anew``: instead of every earlier
        one; always so for the first, so no marker of another campaign stays), and every
        pose's residual."""
        anew, self._drawn = anew or not self._drawn, True
        model = "before" if self._calibrated is None else "after"
        measured = np.array([self._measured[i] for i in indices])
        predicted = np.array([self._predicted[i] for i in indices])
        every = sorted(self._residual)
        lengths = np.array([self._residual[i] for i in every])
        scene = payloads.residual_scene(indices, measured, predicted, model, anew=anew)
        residuals = payloads.residuals(every, lengths, model)
        return [("/campaign/residuals", scene), ("/campaign/residual_mm", residuals)]
