"""Choosing poses that maximise observability: a DETMAX exchange on the D-optimality criterion.

The information of a pose set is ``M = sum_i J_i^T J_i`` over its identification Jacobians
(3 x p each, identifiable parameters only, columns scaled). DETMAX (Mitchell, 1974) starts from a
random subset and repeatedly adds the candidate that raises ``det M`` most and drops the member
whose loss lowers it least, until an exchange no longer helps. Both are rank-3 updates:
``det(M + J^T J) = det M * det(I + J M^-1 J^T)``, evaluated for all candidates at once.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from katanad.kinematics.model import FloatArray


def _gain(jac: FloatArray, m_inv: FloatArray, sign: float) -> FloatArray:
    """det(I + sign * J M^-1 J^T) for each pose's (3, p) Jacobian."""
    inner = np.einsum("nip,pq,njq->nij", jac, m_inv, jac)
    gain: FloatArray = np.linalg.det(np.eye(3) + sign * inner)
    return gain


def detmax(
    jacobians: FloatArray,
    count: int,
    rng: np.random.Generator,
    max_exchanges: int = 500,
    progress: Callable[[int, int], None] | None = None,
) -> NDArray[np.intp]:
    """Indices of ``count`` poses out of the candidates' Jacobians (N, 3, p) maximising det M.

    ``progress(exchanges, max_exchanges)`` is called after each exchange that improved det M."""
    n, _, p = jacobians.shape
    if not 3 * count > p or count > n:
        raise ValueError(f"cannot choose {count} of {n} candidates for {p} parameters")
    scale = np.linalg.norm(jacobians, axis=(0, 1))
    jac = jacobians / np.where(scale > 0, scale, 1.0)
    chosen = np.zeros(n, dtype=bool)
    chosen[rng.choice(n, count, replace=False)] = True
    for exchange in range(1, max_exchanges + 1):
        m = np.einsum("nip,niq->pq", jac[chosen], jac[chosen])
        m_inv = np.linalg.pinv(m)
        outside = np.flatnonzero(~chosen)
        add = outside[int(np.argmax(_gain(jac[outside], m_inv, 1.0)))]
        m_add = m + jac[add].T @ jac[add]
        inside = np.append(np.flatnonzero(chosen), add)
        loss = _gain(jac[inside], np.linalg.pinv(m_add), -1.0)
        drop = inside[int(np.argmax(loss))]
        # Adding then dropping the same pose, or a net loss, means no exchange improves det M.
        before = np.linalg.slogdet(m)[1]
        after = np.linalg.slogdet(m_add - jac[drop].T @ jac[drop])[1]
        if drop == add or after <= before + 1e-9:
            break
        chosen[add], chosen[drop] = True, False
        if progress is not None:
            progress(exchange, max_exchanges)
    return np.flatnonzero(chosen)
