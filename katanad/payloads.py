"""The JSON payloads katanad records and publishes: one builder per schema in ``protocols/schemas``.

The runner, the service and the recorder all build their messages here, so a schema has one
place in the code that decides its fields. ``katanad.CampaignPose`` is the exception that proves
the rule: its record type (``katanad.recording.pose_record.PoseRecord``) owns both directions,
since the reader parses it back. ``katanad.CalibrationResult`` is
``CalibrationResult.to_json()``, next to the result it describes.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterator, Mapping, Sequence
from typing import Any

import numpy as np

from katanad import __version__
from katanad.arm import JointState, StoredModel
from katanad.drivers.rotations import quaternion_of
from katanad.drivers.tracker import PoseSample, TrackerFrame
from katanad.kinematics.model import FloatArray, effects_to_mapping, parameters_to_mapping

#: What a JSON payload is to its builders and senders.
Payload = dict[str, Any]


def joint_state(state: JointState) -> Payload:
    """``katanad.JointState``: one SYNC round of the five joints, stamped now."""
    return {
        "q_deg": state.q_deg.tolist(),
        "encoder": [int(c) for c in state.counts],
        "moving": not state.target_reached,
        "stamp": time.time(),
    }


def tracker_frames(frames: Sequence[TrackerFrame]) -> list[Payload]:
    """``katanad.TrackerFrame`` of each frame. A frame's quaternion goes out as the tracker sent
    it; a marker fit has only its rotation matrix, and those are converted in one batch."""
    fitted = [f for f in frames if f.valid and f.quaternion is None]
    converted: Iterator[FloatArray] = iter(
        quaternion_of(np.array([f.rotation for f in fitted])) if fitted else ()
    )
    out = []
    for frame in frames:
        pose = None
        if frame.valid:
            quaternion = frame.quaternion if frame.quaternion is not None else next(converted)
            pose = {
                "position_mm": frame.position.tolist(),
                "quaternion": quaternion.tolist(),
                "rms_mm": float(frame.rms_mm),
            }
        markers = None
        if frame.markers is not None:
            markers = [m.tolist() if np.all(np.isfinite(m)) else None for m in frame.markers]
        out.append(
            {
                "frame": int(frame.frame),
                "valid": bool(frame.valid),
                "pose": pose,
                "markers_mm": markers,
                "stamp": float(frame.timestamp),
            }
        )
    return out


def campaign_event(
    kind: str,
    message: str,
    pose_index: int | None = None,
    campaign_id: str | None = None,
    stamp: float | None = None,
) -> Payload:
    """``katanad.CampaignEvent``. A campaign's events name it; a refused control request has no
    campaign and carries its time instead."""
    event: Payload = {"kind": kind, "message": message, "pose_index": pose_index}
    if campaign_id is not None:
        event["campaign_id"] = campaign_id
    if stamp is not None:
        event["stamp"] = stamp
    return event


def campaign_progress(
    campaign_id: str,
    phase: str,
    pose: int,
    poses: int,
    elapsed_s: float,
    eta_s: float | None,
    last_error: str | None,
) -> Payload:
    """``katanad.CampaignProgress``."""
    return {
        "campaign_id": campaign_id,
        "phase": phase,
        "pose": int(pose),
        "poses": int(poses),
        "elapsed_s": round(elapsed_s, 3),
        "eta_s": None if eta_s is None else round(eta_s, 1),
        "last_error": last_error,
    }


def verification_pose(
    model: str,
    target_index: int,
    target_mm: FloatArray,
    state: JointState,
    position_mm: FloatArray,
    error_mm: float,
) -> Payload:
    """``katanad.VerificationPose``: one target reached with ``model`` and where the tool went."""
    return {
        "model": model,
        "target_index": int(target_index),
        "target_mm": target_mm.tolist(),
        "q_deg": state.q_deg.tolist(),
        "encoder": [int(c) for c in state.counts],
        "position_mm": position_mm.tolist(),
        "error_mm": float(error_mm),
    }


def iso9283_attained(
    model: str,
    pose: str,
    cycle: int,
    commanded: tuple[FloatArray, FloatArray],
    attained: tuple[FloatArray, FloatArray],
    state: JointState,
) -> Payload:
    """``katanad.Iso9283Attained``: one ISO 9283 pose commanded with ``model`` in ``cycle``;
    ``commanded`` and ``attained`` are (position mm, a b c deg)."""
    return {
        "model": model,
        "pose": pose,
        "cycle": int(cycle),
        "commanded_mm": commanded[0].tolist(),
        "attained_mm": attained[0].tolist(),
        "commanded_abc_deg": commanded[1].tolist(),
        "attained_abc_deg": attained[1].tolist(),
        "q_deg": state.q_deg.tolist(),
        "encoder": [int(c) for c in state.counts],
    }


def arm_parameters(action: str, stored: StoredModel) -> Payload:
    """``katanad.ArmParameters``: the model read from or written to the arm, with the stamp and
    calibration id ``stored`` holds."""
    return {
        "action": action,
        "parameters": parameters_to_mapping(stored.params),
        "joint_effects": effects_to_mapping(stored.effects),
        "stamp": int(max(stored.stamps.values())),
        "calibration_id": int(next(iter(stored.calibration_ids.values()))),
    }


def _time(stamp: float) -> Payload:
    """A Foxglove ``Time`` of a Unix time (s)."""
    return {"sec": int(stamp), "nsec": int((stamp % 1) * 1e9)}


def _pose(position_mm: FloatArray, rotation: FloatArray) -> tuple[Payload, Payload]:
    """A Foxglove translation (metres) and quaternion of a position (mm) and rotation matrix."""
    w, x, y, z = quaternion_of(rotation).tolist()
    translation = dict(zip("xyz", (np.asarray(position_mm) / 1000.0).tolist(), strict=True))
    return translation, {"x": x, "y": y, "z": z, "w": w}


def _transform(
    parent: str, child: str, position_mm: FloatArray, rotation: FloatArray, stamp: float
) -> Payload:
    translation, quaternion = _pose(position_mm, rotation)
    return {
        "timestamp": _time(stamp),
        "parent_frame_id": parent,
        "child_frame_id": child,
        "translation": translation,
        "rotation": quaternion,
    }


def frame_transform(sample: PoseSample) -> Payload:
    """``foxglove.FrameTransform`` of a measured tool pose (base -> tool, metres), for viewers."""
    return _transform("base", "tool", sample.position, sample.rotation, time.time())


def frame_transforms(
    frames: Sequence[tuple[str, str, FloatArray]], stamp: float | None = None
) -> Payload:
    """``foxglove.FrameTransforms`` of (parent, child, 4x4 transform in mm) triples (their
    quaternions in one batch)."""
    now = _time(time.time() if stamp is None else stamp)
    if not frames:
        return {"transforms": []}
    matrices = np.array([matrix for _, _, matrix in frames])
    quaternions = quaternion_of(matrices[:, :3, :3]).tolist()
    origins = (matrices[:, :3, 3] / 1000.0).tolist()
    return {
        "transforms": [
            {
                "timestamp": now,
                "parent_frame_id": parent,
                "child_frame_id": child,
                "translation": {"x": x, "y": y, "z": z},
                "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
            }
            for (parent, child, _), (x, y, z), (qw, qx, qy, qz) in zip(
                frames, origins, quaternions, strict=True
            )
        ]
    }


def joint_states(names: Sequence[str], ros_rad: FloatArray, state: Mapping[str, Any]) -> Payload:
    """``katanad.JointStates``: a ``katanad.JointState`` payload ``state`` for viewers, with the
    joints' katana_description names and their ROS values (rad)."""
    return {"name": list(names), "position": [float(v) for v in ros_rad], **state}


def robot_description(urdf: str, source: str) -> Payload:
    """``katanad.RobotDescription``: the arm's URDF and the model it was written from."""
    return {"data": urdf, "source": source}


#: Residual markers (topic /campaign/residuals): the arrow's length per mm of residual.
RESIDUAL_SCALE = 100.0
_WHITE = {"r": 1.0, "g": 1.0, "b": 1.0, "a": 1.0}


def _colour(model: str) -> Payload:
    return {"r": 0.9, "g": 0.3, "b": 0.1, "a": 1.0} if model == "before" else {
        "r": 0.1, "g": 0.7, "b": 0.3, "a": 1.0}  # fmt: skip


def residual_scene(
    pose_indices: Sequence[int],
    measured_mm: FloatArray,
    predicted_mm: FloatArray,
    model: str,
    stamp: float | None = None,
    anew: bool = False,
) -> Payload:
    """``foxglove.SceneUpdate`` of the residuals: per measured pose (entity ``pose-<index>``, frame
    ``base``) a 4 mm sphere at the measured point, an arrow from it towards the prediction of
    ``model`` (``before``: the model the arm held; ``after``: the calibrated one), its length
    ``RESIDUAL_SCALE`` times the residual, and the residual in mm as text. Vectorised: the
    rotations of all arrows in one batch. ``anew``: every earlier marker deleted first (a
    viewer applies the deletions before the entities)."""
    now = _time(time.time() if stamp is None else stamp)
    measured = np.asarray(measured_mm, dtype=float).reshape(-1, 3)
    residual = np.asarray(predicted_mm, dtype=float).reshape(-1, 3) - measured
    lengths = np.linalg.norm(residual, axis=1).tolist()
    quaternions = quaternion_of(_turn_x_to(residual)).tolist() if len(measured) else []
    points = (measured / 1000.0).tolist()
    colour = _colour(model)
    entities = []
    for index, (x, y, z), (qw, qx, qy, qz), length in zip(
        pose_indices, points, quaternions, lengths, strict=True
    ):
        here = {"x": x, "y": y, "z": z}
        shaft = RESIDUAL_SCALE * length / 1000.0
        entities.append({
            "timestamp": now, "frame_id": "base", "id": f"pose-{int(index)}",
            "lifetime": {"sec": 0, "nsec": 0}, "frame_locked": False,
            "metadata": [{"key": "model", "value": model},
                         {"key": "residual_mm", "value": f"{length:.4f}"}],
            "arrows": [{"pose": {"position": here,
                                 "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}},
                        "shaft_length": 0.8 * shaft, "shaft_diameter": 0.001,
                        "head_length": 0.2 * shaft, "head_diameter": 0.003, "color": colour}],
            "cubes": [], "cylinders": [], "lines": [], "triangles": [], "models": [],
            "spheres": [{"pose": {"position": here, "orientation": _IDENTITY},
                         "size": {"x": 0.004, "y": 0.004, "z": 0.004}, "color": _WHITE}],
            "texts": [{"pose": {"position": {"x": x, "y": y, "z": z + 0.01},
                                "orientation": _IDENTITY},
                       "billboard": True, "font_size": 12.0, "scale_invariant": True,
                       "color": _WHITE, "text": f"{length:.3f} mm"}],
        })  # fmt: skip
    deletions = [{"timestamp": now, "type": 1, "id": ""}] if anew else []  # 1: ALL
    return {"deletions": deletions, "entities": entities}


def residuals(pose_indices: Sequence[int], residual_mm: FloatArray, model: str) -> Payload:
    """``katanad.Residuals``: each measured pose's residual (mm) against ``model``."""
    values = [float(v) for v in residual_mm]
    return {
        "model": model,
        "pose_index": [int(i) for i in pose_indices],
        "residual_mm": values,
        "mean_mm": float(np.mean(values)) if values else 0.0,
    }


_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


def _turn_x_to(directions: FloatArray) -> FloatArray:
    """Rotations (n, 3, 3) taking +x to each of ``directions`` (n, 3) (the identity for a zero
    vector): the arrows' poses."""
    d = np.asarray(directions, dtype=float)
    n = np.linalg.norm(d, axis=1, keepdims=True)
    x = np.where(n > 0, d / np.where(n > 0, n, 1.0), [1.0, 0.0, 0.0])
    helper = np.where(np.abs(x[:, 2:3]) < 0.9, [0.0, 0.0, 1.0], [0.0, 1.0, 0.0])
    y = np.cross(helper, x)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    out: FloatArray = np.stack([x, y, np.cross(x, y)], axis=-1)
    return out


def control_accepted(
    campaign_id: str,
    *,
    directory: str | None = None,
    notes: Sequence[str] | None = None,
    message: str | None = None,
) -> Payload:
    """``katanad.ControlReply`` of a request acted on (the schema's ``ok: true`` branch)."""
    reply: Payload = {"ok": True, "campaign_id": campaign_id}
    if directory is not None:
        reply["directory"] = directory
    if notes is not None:
        reply["notes"] = list(notes)
    if message is not None:
        reply["message"] = message
    return reply


def control_refused(error: str, exit_code: int, campaign_id: str | None = None) -> Payload:
    """``katanad.ControlReply`` of a refused request (the ``ok: false`` branch): why, what the CLI
    exits with, and the campaign that stands in the way, if one does."""
    reply: Payload = {"ok": False, "error": error}
    if campaign_id is not None:
        reply["campaign_id"] = campaign_id
    reply["exit_code"] = exit_code
    return reply


_NMT_NAMES = {0: "boot-up", 4: "stopped", 5: "operational", 127: "pre-operational"}


def _node(node: int, age_s: float | None, nmt: int | None, limit_s: float) -> Payload:
    return {
        "node": node,
        "name": "gripper" if node == 6 else f"joint {node}",
        "nmt": None if nmt is None else _NMT_NAMES.get(nmt, f"state {nmt}"),
        "heartbeat_age_s": None if age_s is None else round(age_s, 3),
        "alive": age_s is not None and age_s <= limit_s and nmt == 5,
    }


def service_status(
    *,
    robot: str,
    state: str,
    uptime_s: float,
    bus_kind: str,
    bus_at: str,
    bus_error: str | None,
    heartbeats: Mapping[int, tuple[float | None, int | None]],
    heartbeat_limit_s: float,
    arm: Payload | None,
    tracker: Payload,
    model: StoredModel,
    campaign: Payload,
    control_enabled: bool,
    data_directory: str,
) -> Payload:
    """``katanad.ServiceStatus``: the reply to ``katana/<robot>/status``. ``heartbeats`` maps each
    node to the age of its last heartbeat and the NMT state it reported (None: none yet); a node
    is alive while operational and heard within ``heartbeat_limit_s``."""
    nodes = [_node(n, age, nmt, heartbeat_limit_s) for n, (age, nmt) in heartbeats.items()]
    ids = sorted(set(model.calibration_ids.values()))
    return {
        "robot": robot,
        "software": {"name": "katanad", "version": __version__},
        "state": state,
        "uptime_s": round(uptime_s, 3),
        "pid": os.getpid(),
        "bus": {
            "kind": bus_kind,
            "at": bus_at,
            "error": bus_error,
            "connected_nodes": [n["node"] for n in nodes if n["alive"]],
            "nodes": nodes,
        },
        "arm": arm,
        "tracker": tracker,
        "calibration": {
            "stamp": int(max(model.stamps.values())),
            "calibration_id": int(ids[0]) if len(ids) == 1 else None,
            "stamps": {str(n): int(s) for n, s in model.stamps.items()},
            "calibration_ids": {str(n): int(c) for n, c in model.calibration_ids.items()},
            "joint_effects": bool(model.effects.any()),
        },
        "campaign": campaign,
        "control": {"enabled": control_enabled},
        "data_directory": data_directory,
    }
