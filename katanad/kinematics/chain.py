"""The chain as constant link transforms and joint rotations: FK's fast paths for one model.

With one parameter set shared by every configuration, each link's transform splits into a
constant part and its joint's rotation, ``T_i(q_i) = K_i Rz(q_i)``, and the tool pose is
``K1 Rz(q1) K2 Rz(q2) ... K5 Rz(q5) K6``. The ``K_i`` are computed once per parameter set
(``forward.link_transforms``, from the general walk, so the conventions live in one place);
per configuration only the five joint rotations remain. Two evaluations of the product:

- one configuration in plain Python floats (``pose_one``): numpy's per-call overhead is the whole
  cost of a 4x4 product, so twelve floats per frame beat any array code;
- many configurations (``pose_many``): the state is kept as (column, row, configuration), so a
  constant ``K_i`` is one matrix product over all configurations and a joint rotation mixes two
  contiguous (3, n) planes. It runs in blocks of ``BLOCK`` configurations, a size whose working
  set stays in the core's cache (the walk is memory-bound otherwise; numpy's own ufunc buffer is
  the same 8192 elements).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from katanad.kinematics.model import N_JOINTS, FloatArray

#: Configurations per block of the batch product (see the module docstring).
BLOCK = 8192
_HALF_RADIAN_PER_DEGREE = math.pi / 360.0

#: The frame of one joint in the base frame: its rotation axis and a point on it.
JointFrame = tuple[tuple[float, float, float], tuple[float, float, float]]


@dataclass(frozen=True)
class LinkTransforms:
    """The constant part ``K_i`` of links 1..6 for one parameter set, in both forms the paths use.

    ``rows`` holds each ``K_i`` as twelve floats (rows of the 3x4 rigid transform) for the scalar
    path; ``transposed`` holds the 4x4 ``K_i^T`` (read-only) for the batch path, which multiplies
    columns of the accumulated transform.
    """

    rows: tuple[tuple[float, ...], ...]
    transposed: FloatArray

    @classmethod
    def from_matrices(cls, matrices: FloatArray) -> LinkTransforms:
        """From the six 3x4 transforms ``[R | t]`` (6, 3, 4)."""
        rows = tuple(map(tuple, matrices.reshape(len(matrices), 12).tolist()))
        full = np.zeros((len(matrices), 4, 4))
        full[:, :3, :] = matrices
        full[:, 3, 3] = 1.0
        transposed = np.ascontiguousarray(np.swapaxes(full, 1, 2))
        transposed.setflags(write=False)
        return cls(rows, transposed)


def pose_one(
    q_deg: Sequence[float], links: LinkTransforms, joint_frames: list[JointFrame] | None = None
) -> tuple[float, ...]:
    """Tool pose of one configuration as twelve floats: the rows of ``[R | p]``.

    If ``joint_frames`` is given, the frames of joints 1..5 are appended to it (what a joint
    Jacobian needs: joint i turns the tool point about its axis through its origin).
    """
    a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23 = links.rows[0]
    for q, k in zip(q_deg, links.rows[1:], strict=True):
        if joint_frames is not None:
            joint_frames.append(((a02, a12, a22), (a03, a13, a23)))
        # A <- A Rz(q): the x and y columns turn about z.
        c, s = math.cos(math.radians(q)), math.sin(math.radians(q))
        a00, a01 = c * a00 + s * a01, c * a01 - s * a00
        a10, a11 = c * a10 + s * a11, c * a11 - s * a10
        a20, a21 = c * a20 + s * a21, c * a21 - s * a20
        # A <- A K: rotation times rotation, and K's offset carried into the base frame.
        k00, k01, k02, k03, k10, k11, k12, k13, k20, k21, k22, k23 = k
        a03 += a00 * k03 + a01 * k13 + a02 * k23
        a13 += a10 * k03 + a11 * k13 + a12 * k23
        a23 += a20 * k03 + a21 * k13 + a22 * k23
        a00, a01, a02 = (
            a00 * k00 + a01 * k10 + a02 * k20,
            a00 * k01 + a01 * k11 + a02 * k21,
            a00 * k02 + a01 * k12 + a02 * k22,
        )
        a10, a11, a12 = (
            a10 * k00 + a11 * k10 + a12 * k20,
            a10 * k01 + a11 * k11 + a12 * k21,
            a10 * k02 + a11 * k12 + a12 * k22,
        )
        a20, a21, a22 = (
            a20 * k00 + a21 * k10 + a22 * k20,
            a20 * k01 + a21 * k11 + a22 * k21,
            a20 * k02 + a21 * k12 + a22 * k22,
        )
    return a00, a01, a02, a03, a10, a11, a12, a13, a20, a21, a22, a23


def pose_many(q_deg: FloatArray, links: LinkTransforms) -> tuple[FloatArray, FloatArray]:
    """Tool positions (N, 3) and rotations (N, 3, 3) of the rows of ``q_deg`` (N, 5)."""
    n = q_deg.shape[0]
    position = np.empty((n, 3))
    rotation = np.empty((n, 3, 3))
    for start in range(0, n, BLOCK):
        stop = min(start + BLOCK, n)
        _pose_block(q_deg[start:stop], links, position[start:stop], rotation[start:stop])
    return position, rotation


def _pose_block(
    q_deg: FloatArray, links: LinkTransforms, position: FloatArray, rotation: FloatArray
) -> None:
    n = q_deg.shape[0]
    cos, sin = _joint_cos_sin(q_deg)
    # state[j, r, k]: entry (r, j) of configuration k's accumulated transform; starts at I.
    state = np.zeros((4, 3, n))
    for axis in range(3):
        state[axis, axis] = 1.0
    spare = np.empty_like(state)
    for link, k_transposed in enumerate(links.transposed):
        # A <- A K for all configurations at once: (4, 4) @ (4, 3n).
        np.matmul(k_transposed, state.reshape(4, 3 * n), out=spare.reshape(4, 3 * n))
        state, spare = spare, state
        if link < N_JOINTS:  # A <- A Rz(q): the x and y columns turn about z.
            x, y = state[0], state[1]
            sin_x = sin[link] * x
            x *= cos[link]
            x += sin[link] * y
            y *= cos[link]
            y -= sin_x
    position[...] = state[3].T
    rotation[...] = np.transpose(state[:3], (2, 1, 0))


def _joint_cos_sin(q_deg: FloatArray) -> tuple[FloatArray, FloatArray]:
    """cos and sin of the joint angles, each (5, n), from t = tan(q / 2).

    With AVX-512, numpy's float64 tan is vectorised where its cos and sin call the C library
    per element (a fifth of their cost here); without, it is one library call instead of two.
    cos = 2 / (1 + t^2) - 1 and sin = 2 t / (1 + t^2) keep the absolute error at a few 1e-16
    over the whole turn (t is finite for any finite angle; large near 180 deg, where both
    formulas stay accurate).
    """
    t = np.multiply(q_deg.T, _HALF_RADIAN_PER_DEGREE, order="C")
    np.tan(t, out=t)
    scale = t * t
    scale += 1.0
    np.divide(2.0, scale, out=scale)
    cos = scale - 1.0
    t *= scale
    return cos, t
