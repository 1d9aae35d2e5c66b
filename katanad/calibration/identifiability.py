"""Which parameters the measurements can tell apart, found from the data, never from a list.

The identification Jacobian of all poses is stacked (3 rows per pose for position data) and its
columns scaled to unit length, so millimetres and degrees compare. Candidates are then taken in
the model's order, base to tool, and each is kept only if its column adds a direction the kept
ones do not already span (relative residual above ``tolerance``). A rejected parameter moves the
tool exactly as a combination of kept ones does; it is held at its starting value and reported
with the kept parameters it duplicates. Taking candidates in chain order makes the choice
deterministic: of a dependent pair, the one nearer the tool is held.

Observability indices follow Sun & Hollerbach (2008), on the singular values s_1 >= ... >= s_p
of the scaled Jacobian of the kept columns with L poses:
O1 = (s_1 ... s_p)^(1/p) / sqrt(L), O2 = s_p / s_1, O3 = s_p, O4 = s_p^2 / s_1,
O5 = 1 / sum(1 / s_i).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from katanad.kinematics.model import FloatArray

#: Relative residual below which a column counts as a combination of the kept ones. Exact
#: dependencies give ~1e-16, but encoder quantisation blurs them to ~1e-4; a direction that weak
#: would amplify measurement noise a thousandfold, so it is held rather than identified.
DEFAULT_TOLERANCE = 1e-3
#: A kept parameter is named as a partner when its coefficient is at least this share of the
#: largest one in the combination.
_PARTNER_SHARE = 0.05


@dataclass(frozen=True)
class Dependency:
    """A parameter held because kept ones reproduce its effect: ``name = sum(coef * partner)``."""

    name: str
    partners: dict[str, float]  # coefficient in scaled units (unit-length columns)

    def describe(self) -> str:
        terms = " + ".join(f"{c:+.3f}*{p}" for p, c in self.partners.items())
        return f"{self.name} moves the tool as {terms}"


@dataclass(frozen=True)
class Identifiability:
    """The rank analysis of a stacked Jacobian."""

    identified: list[str]
    fixed: list[str]  # candidates that cannot be separated from the identified ones
    dependencies: list[Dependency]
    singular_values: FloatArray
    poses: int

    @property
    def rank(self) -> int:
        return len(self.identified)

    @property
    def condition(self) -> float:
        s = self.singular_values
        return float(s[0] / s[-1]) if s.size and s[-1] > 0 else float("inf")

    def observability(self) -> dict[str, float]:
        s = self.singular_values
        p = s.size
        return {
            "rank": self.rank,
            "condition": self.condition,
            "O1": float(np.exp(np.log(s).mean()) / np.sqrt(self.poses)),
            "O2": float(s[-1] / s[0]),
            "O3": float(s[-1]),
            "O4": float(s[-1] ** 2 / s[0]),
            "O5": float(1.0 / np.sum(1.0 / s)) if p else 0.0,
        }


def scale_columns(jacobian: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Columns scaled to unit length, and the scales (zero columns keep scale 1)."""
    norms = np.linalg.norm(jacobian, axis=0)
    scales = np.where(norms > 0, norms, 1.0)
    return jacobian / scales, scales


def analyse(
    jacobian: FloatArray,
    names: list[str],
    poses: int,
    tolerance: float = DEFAULT_TOLERANCE,
) -> Identifiability:
    """Rank analysis of the stacked Jacobian ``(rows, len(names))`` of ``poses`` poses."""
    scaled, _ = scale_columns(jacobian)
    kept: list[int] = []
    basis = np.zeros((scaled.shape[0], 0))
    dependencies: list[Dependency] = []
    fixed: list[str] = []
    for column, name in enumerate(names):
        c = scaled[:, column]
        if not np.any(c):
            fixed.append(name)
            dependencies.append(Dependency(name, {}))
            continue
        residual = c - basis @ (basis.T @ c)
        if np.linalg.norm(residual) > tolerance:
            kept.append(column)
            basis = np.column_stack([basis, residual / np.linalg.norm(residual)])
            continue
        coef, *_ = np.linalg.lstsq(scaled[:, kept], c, rcond=None)
        share = np.abs(coef) >= _PARTNER_SHARE * np.abs(coef).max()
        partners = {names[kept[i]]: float(coef[i]) for i in np.flatnonzero(share)}
        fixed.append(name)
        dependencies.append(Dependency(name, partners))
    singular = np.zeros(0)
    if kept:
        singular = np.asarray(np.linalg.svd(scaled[:, kept], compute_uv=False), dtype=np.float64)
    return Identifiability([names[i] for i in kept], fixed, dependencies, singular, poses)
