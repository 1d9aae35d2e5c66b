"""The paper's tables as text: Tables 2/3 (parameters) and Table 4 (errors), for reports."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from katanad.calibration.identify import CalibrationResult
from katanad.kinematics.model import LINKS, PARAMETER_NAMES, FloatArray

_ERROR_ROWS = (
    ("dx", "|dX| mm"),
    ("dy", "|dY| mm"),
    ("dz", "|dZ| mm"),
    ("dp", "|dP| mm"),
    ("dphi", "|dphi| deg"),
    ("dtheta", "|dtheta| deg"),
    ("dpsi", "|dpsi| deg"),
    ("drot", "rotation deg"),
)


def parameter_table(params: FloatArray, identified: Sequence[str], title: str) -> str:
    """Table 2/3 layout: a row per joint; '-' where the parameter was not identified.

    ``dtheta`` is the identified zero offset; the other columns are absolute values.
    """
    lines = [
        title,
        f"{'joint':>5} {'alpha_i-1 deg':>14} {'a_i-1 mm':>10} {'dtheta_i deg':>13} "
        f"{'beta_i-1 deg':>13} {'d_i mm':>9}",
    ]
    for link in LINKS:
        cells = []
        for index, width, digits in (
            (link.alpha, 14, 4),
            (link.a, 10, 3),
            (link.theta, 13, 4),
            (link.beta, 13, 4),
            (link.d, 9, 3),
        ):
            if index is None or PARAMETER_NAMES[index] not in identified:
                cells.append(f"{'-':>{width}}")
            else:
                cells.append(f"{params[index]:>{width}.{digits}f}")
        lines.append(f"{link.joint:>5} " + " ".join(cells))
    return "\n".join(lines)


def error_table(columns: Mapping[str, Mapping[str, float]], title: str) -> str:
    """Table 4 layout: mean absolute errors, one column per stage (before, each method)."""
    header = f"{'pose parameter':<15}" + "".join(f"{name:>14}" for name in columns)
    lines = [title, header]
    for key, label in _ERROR_ROWS:
        if all(key in col for col in columns.values()):
            lines.append(f"{label:<15}" + "".join(f"{col[key]:>14.4f}" for col in columns.values()))
    return "\n".join(lines)


def calibration_report(results: Sequence[CalibrationResult]) -> str:
    """The full text report of one or more methods run on the same data."""
    first = results[0]
    ident = first.identifiability
    obs = ident.observability()
    out = [
        f"calibration poses: {first.calibration_poses}"
        + (f", validation poses: {first.validation['poses']}" if first.validation else ""),
        f"identifiability: rank {ident.rank} of {ident.rank + len(ident.fixed)} candidates, "
        f"condition {obs['condition']:.1f}, O1 {obs['O1']:.4g} O2 {obs['O2']:.4g} "
        f"O3 {obs['O3']:.4g} O4 {obs['O4']:.4g} O5 {obs['O5']:.4g}",
    ]
    for dep in ident.dependencies:
        out.append(
            f"  held at start value: {dep.describe()}"
            if dep.partners
            else f"  held: {dep.name} has no effect on the tool position"
        )
    for result in results:
        out.append("")
        out.append(
            parameter_table(
                result.parameters,
                result.identifiability.identified,
                f"[{result.method}] identified parameters",
            )
        )
        largest = sorted(result.std_errors.items(), key=lambda kv: -kv[1])[:3]
        out.append("  largest standard errors: " + ", ".join(f"{k} {v:.2g}" for k, v in largest))
        for o in result.outliers:
            verb = "rejected" if o.pose_id in result.rejected else "flagged (use --reject-outliers)"
            out.append(f"  outlier pose {o.pose_id}: residual {o.residual_mm:.3f} mm, {verb}")
    table: dict[str, Mapping[str, Any]] = {}
    if first.validation:
        table["before"] = first.validation["before"]
        table.update({r.method: r.validation["after"] for r in results if r.validation})
        out += [
            "",
            error_table(table, f"held-out validation, mean over {first.validation['poses']} poses"),
        ]
    else:
        table["before"] = first.calibration_error["before"]
        table.update({r.method: r.calibration_error["after"] for r in results})
        out += ["", error_table(table, "calibration poses (no held-out set)")]
    return "\n".join(out)
