"""A campaign as the live view shows it: what the runner publishes and records, turned into the
live topics (``katanad.live.server.LIVE_TOPICS``) and forwarded as recorded (``FORWARDED``).

- ``/robot_description`` (topic and parameter): the URDF of the model the arm holds, as the
  campaign records it (``katanad.recording.scene``: read at the start, then whatever is written
  or put back); before a campaign, the model the service read (``model``).
- ``/tf``: the arm's link chain as the URDF has it (``katanad.interchange.urdf.chain_frames``)
  at the latest joint state (a measured pose, a verification or ISO 9283 target), from the
  model the arm holds; ``base -> tracker`` (the plan's registration) and ``base -> tool`` (the
  last measured tool pose, as recorded).
- ``/joint_states``: the latest joint state with katana_description's names and ROS values.
- ``/campaign/residuals``, ``/campaign/residual_mm``: as recorded (``katanad.recording.scene``:
  per measured pose its marker against the model the arm held, after the fit every pose's
  against the calibrated model); a client subscribing later gets the whole scene so far.
- ``/campaign/progress`` as published; the recorded topics as recorded (events included).

Runs on the campaign's thread (``TelemetrySink``): each call builds a few messages and hands them
to the server. A failure here is logged once and never reaches the campaign.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from katanad import payloads
from katanad.arm.ros_joints import arm_ros_joints
from katanad.drivers.rotations import matrix_of
from katanad.drivers.tracker import BaseTransform
from katanad.interchange.urdf import JOINT_NAMES, chain_frames, joint_origins
from katanad.kinematics.model import NOMINAL, FloatArray, parameters_from_mapping
from katanad.live.server import FORWARDED, ROBOT_DESCRIPTION, LiveServer
from katanad.recording.scene import JOINT_TOPICS, robot_description

log = logging.getLogger(__name__)

RESIDUALS = "/campaign/residuals"


class LiveView:
    """Feeds ``server`` from a campaign (or the service). ``kni_config``: the arm's KNI
    configuration (None: the stock mapping, as a CANopen arm has); ``registration``: where the
    tracker stands (the plan's ``tracker.base_*``)."""

    def __init__(
        self,
        server: LiveServer,
        kni_config: Path | None = None,
        registration: BaseTransform | None = None,
        source: str = "katanad",
    ) -> None:
        self.server = server
        self._kni_config = kni_config
        self._joints = arm_ros_joints(kni_config)
        self._source = source
        self._q: FloatArray | None = None
        self._tool: dict[str, Any] | None = None
        self._markers: dict[str, Any] = {}  # the residual scene so far, by entity id
        self._scene: tuple[Any, ...] = ()  # its entities, as a subscriber is sent them
        self._fixed: list[tuple[str, str, FloatArray]] = []
        self._seen: tuple[str, str, FloatArray] | None = None  # the tracked tool, if in view
        if registration is not None:  # p_tracker = R p_base + t: the tracker frame in base
            matrix = np.eye(4)
            matrix[:3, :3] = registration.rotation.T
            matrix[:3, 3] = -registration.rotation.T @ registration.translation
            self._fixed.append(("base", "tracker", matrix))
        self._failed = False
        self.model("read", NOMINAL, "before anything was read from the arm")

    # -- TelemetrySink -----------------------------------------------------------------------

    def published(self, suffix: str, payload: Mapping[str, Any]) -> None:
        self._guard(self._published, suffix, payload)

    def recorded(self, topic: str, message: Mapping[str, Any]) -> None:
        self._guard(self._recorded, topic, message)

    # -- what changes the view ---------------------------------------------------------------

    def model(self, action: str, params: FloatArray, what: str = "") -> None:
        """The arm's model (``action`` read, write, restore) outside a campaign (a campaign's
        come with its recording): the URDF and the link frames."""
        description = robot_description(self._source, action, params, self._kni_config, what)
        self._description(description)
        self.server.publish(ROBOT_DESCRIPTION, description)
        self._held(params)

    def _held(self, params: FloatArray) -> None:
        """The model the arm holds: the link frames."""
        self._origins = joint_origins(np.asarray(params, dtype=float), self._joints)
        self._publish_frames()

    def _description(self, description: Mapping[str, Any]) -> None:
        """The URDF: the server parameter, before any client is told it changed."""
        self.server.set_parameter(ROBOT_DESCRIPTION, str(description["data"]))

    def joints(self, state: Mapping[str, Any]) -> None:
        """A ``katanad.JointState`` payload (or any message with ``q_deg`` and ``encoder``)."""
        self._q = np.asarray(state["q_deg"], dtype=float)
        ros = np.radians((self._q - self._joints.offset_deg) / self._joints.sign)
        joint_state = {k: state[k] for k in ("q_deg", "encoder", "moving", "stamp") if k in state}
        self.server.publish("/joint_states", payloads.joint_states(JOINT_NAMES, ros, joint_state))
        self._publish_frames()

    def _published(self, suffix: str, payload: Mapping[str, Any]) -> None:
        if suffix == "campaign/progress":
            self.server.publish("/campaign/progress", payload)
        elif suffix == "state/joints":  # the service's, between campaigns
            self.joints(payload)
        elif suffix == "tracker/pose":  # the service's: the tool where the tracker sees it
            self._tracked(payload)

    def _tracked(self, frame: Mapping[str, Any]) -> None:
        """``tracker -> tracked_tool`` of a ``katanad.TrackerFrame`` (dropped while invalid)."""
        pose = frame.get("pose")
        if not frame.get("valid") or pose is None:
            self._seen = None
        else:
            matrix = np.eye(4)
            matrix[:3, :3] = matrix_of(np.asarray(pose["quaternion"], dtype=float))
            matrix[:3, 3] = pose["position_mm"]
            self._seen = ("tracker", "tracked_tool", matrix)
        self._publish_frames()

    def _recorded(self, topic: str, message: Mapping[str, Any]) -> None:
        try:
            self._update(topic, message)
        finally:  # after: a client told of a write finds the URDF already the written one's
            if topic == RESIDUALS:
                self.server.publish(topic, message, latest=self._whole_scene)
            elif topic in FORWARDED:
                self.server.publish(topic, message)

    def _update(self, topic: str, message: Mapping[str, Any]) -> None:
        if topic in JOINT_TOPICS:
            self.joints(message)
        elif topic == "/tf":  # recorded after the pose's joints: the frames again, with it
            self._tool = dict(message)
            self._publish_frames()
        elif topic == "/arm/parameters":
            self._held(parameters_from_mapping(message["parameters"]))
        elif topic == ROBOT_DESCRIPTION:  # recorded just before the /arm/parameters it shows
            self._description(message)
        elif topic == RESIDUALS:
            self._add_markers(message)

    def _add_markers(self, update: Mapping[str, Any]) -> None:
        """A ``foxglove.SceneUpdate`` applied to the scene so far, as a viewer applies it."""
        for deletion in update.get("deletions", ()):
            if deletion.get("type") == 1:  # ALL
                self._markers.clear()
            else:  # MATCHING_ID
                self._markers.pop(deletion.get("id"), None)
        for entity in update.get("entities", ()):
            self._markers[entity["id"]] = entity
        self._scene = tuple(self._markers.values())  # the SDK's threads read this one

    def _whole_scene(self) -> dict[str, Any]:
        return {"deletions": [], "entities": list(self._scene)}

    # -- messages ----------------------------------------------------------------------------

    def _publish_frames(self) -> None:
        if self._q is None:
            return
        seen = [] if self._seen is None else [self._seen]
        frames = payloads.frame_transforms(
            [*self._fixed, *seen, *chain_frames(self._origins, self._joints, self._q)]
        )
        if self._tool is not None:
            frames["transforms"].append(self._tool)
        self.server.publish("/tf", frames)

    def _guard(self, handler: Any, *args: Any) -> None:
        try:
            handler(*args)
        except Exception:  # the live view never stops a campaign
            if not self._failed:
                self._failed = True
                log.exception("live view: a message could not be shown (later ones may be)")
