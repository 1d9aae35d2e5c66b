"""Rigid-body fit of the tool's markers (Kabsch/Horn), vectorised over frames.

The tool carries M >= 3 markers at known positions in the tool frame (frame 6 of the model, origin
at the tool point). A measured frame gives the tool's rotation R and position t in the measuring
frame with ``marker_i = R @ geometry_i + t``; t is the tool point itself.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..arrays import FloatArray
from .errors import FitResidualError, MarkerMissingError

#: Residual above which a fit is rejected by default: ten times the default tracker noise.
DEFAULT_MAX_RMS_MM = 0.1


@dataclass(frozen=True)
class MarkerGeometry:
    """Marker positions (M, 3) in mm in the tool frame, in the order the tracker reports them."""

    points: FloatArray

    def __post_init__(self) -> None:
        points = np.array(self.points, dtype=float)
        if points.ndim != 2 or points.shape[1] != 3 or points.shape[0] < 3:
            raise ValueError(f"marker geometry must be (M >= 3, 3) in mm, got {points.shape}")
        if not np.all(np.isfinite(points)):
            raise ValueError("marker geometry must be finite")
        spread = np.linalg.svd(points - points.mean(axis=0), compute_uv=False)
        if spread[1] < 1.0:  # mm: the markers must span a plane for the rotation to be defined
            raise ValueError("marker geometry is (nearly) collinear: it cannot fix a rotation")
        points.setflags(write=False)
        object.__setattr__(self, "points", points)

    @property
    def count(self) -> int:
        """Number of markers."""
        return int(self.points.shape[0])


def _circle_geometry(radius_mm: float, angles_deg: tuple[float, ...]) -> MarkerGeometry:
    a = np.radians(angles_deg)
    return MarkerGeometry(np.stack([radius_mm * np.cos(a), radius_mm * np.sin(a), 0 * a], axis=1))


#: Three markers on a 30 mm circle in the tool's x-y plane centred on the tool point (sides
#: 52 mm). Centred, the fitted tool point is the markers' centroid: its noise per axis is the
#: marker noise / sqrt(3), independent of the rotation noise.
DEFAULT_GEOMETRY = _circle_geometry(30.0, (90.0, 210.0, 330.0))


@dataclass(frozen=True)
class RigidFit:
    """Fits of N frames: rotations (N, 3, 3), translations (N, 3) mm, RMS residuals (N,) mm.

    Frames with a missing (NaN) marker have NaN in all three.
    """

    rotation: FloatArray
    translation: FloatArray
    rms: FloatArray


def kabsch(source: FloatArray, target: FloatArray) -> RigidFit:
    """Least-squares rigid transforms with ``target ≈ R @ source + t`` for each of N point sets.

    ``source`` is (M, 3) or (N, M, 3), ``target`` (N, M, 3); rows of ``target`` holding any NaN
    give NaN results rather than a fit to fewer points.
    """
    tgt = np.asarray(target, dtype=float)
    src = np.broadcast_to(np.asarray(source, dtype=float), tgt.shape)
    complete = np.all(np.isfinite(tgt), axis=(1, 2))
    src_c = src.mean(axis=1, keepdims=True)
    tgt_c = np.where(complete[:, None, None], tgt, 0.0).mean(axis=1, keepdims=True)
    tgt_filled = np.where(complete[:, None, None], tgt, tgt_c)
    h = np.einsum("nmi,nmj->nij", src - src_c, tgt_filled - tgt_c)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(np.einsum("nji,nkj->nik", vt, u)))
    d[d == 0] = 1.0
    correction = np.ones((len(d), 3))
    correction[:, 2] = d
    rotation = np.einsum("nji,nj,nkj->nik", vt, correction, u)
    translation = tgt_c[:, 0, :] - np.einsum("nij,nj->ni", rotation, src_c[:, 0, :])
    fitted = np.einsum("nij,nmj->nmi", rotation, src) + translation[:, None, :]
    rms = np.sqrt(np.mean(np.sum((fitted - tgt_filled) ** 2, axis=2), axis=1))
    rotation[~complete] = np.nan
    translation[~complete] = np.nan
    rms[~complete] = np.nan
    return RigidFit(rotation, translation, rms)


def fit_rigid_body(markers: FloatArray, geometry: MarkerGeometry = DEFAULT_GEOMETRY) -> RigidFit:
    """Tool poses of N marker frames (N, M, 3), NaN where a frame has a missing marker."""
    measured = np.asarray(markers, dtype=float)
    if measured.ndim != 3 or measured.shape[1:] != geometry.points.shape:
        raise ValueError(
            f"marker frames must be (N, {geometry.count}, 3) for this geometry, "
            f"got {measured.shape}"
        )
    return kabsch(geometry.points, measured)


def fit_tool_pose(
    markers: FloatArray,
    geometry: MarkerGeometry = DEFAULT_GEOMETRY,
    max_rms_mm: float = DEFAULT_MAX_RMS_MM,
) -> tuple[FloatArray, FloatArray, float]:
    """Rotation (3, 3), tool point (3,) and RMS residual of one marker frame (M, 3).

    Raises :class:`MarkerMissingError` naming the occluded markers, or :class:`FitResidualError`
    when the markers do not match the geometry within ``max_rms_mm``.
    """
    frame = np.asarray(markers, dtype=float)
    if frame.shape != geometry.points.shape:
        raise ValueError(f"a marker frame must be {geometry.points.shape}, got {frame.shape}")
    missing = np.flatnonzero(~np.all(np.isfinite(frame), axis=1))
    if len(missing):
        raise MarkerMissingError(
            f"marker(s) {', '.join(str(int(i)) for i in missing)} missing: no tool pose"
        )
    fit = fit_rigid_body(frame[None], geometry)
    rms = float(fit.rms[0])
    if rms > max_rms_mm:
        raise FitResidualError(
            f"markers do not match the tool geometry: fit RMS {rms:.4f} mm > {max_rms_mm} mm"
        )
    return fit.rotation[0], fit.translation[0], rms
