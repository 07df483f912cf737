"""What the analysis decided by itself, as lines a user reads before the numbers.

The mode and why, the bodies found (or the device and the references), the substrate, and each
result the tool itself finds implausible, with the control that decides it: a device of one
particle (no rotation), references that turn, a body besides the device that moves, the rest
pairs' scatter too high or too low for the fits' errors. The GUI shows these above its tabs (the
implausible ones in orange, and an Export of such a result asks to be pressed again); the report
lists them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

__all__ = ["Decision", "decisions", "implausible"]


@dataclass(frozen=True)
class Decision:
    """One line of what was decided.

    Attributes
    ----------
    text : str
        The line, with the parameters it names in braces (``{mode}``), as the messages have them.
    implausible : bool
        Whether the tool finds this result implausible (shown in orange; Export asks first).
    """

    text: str
    implausible: bool = False


def _count(n, what: str) -> str:
    if n == 1:
        return f"{n} {what}"
    return f"{n} {what[:-1]}ies" if what.endswith("y") else f"{n} {what}s"


def decisions(result) -> list[Decision]:
    """The lines of what ``result`` (a :class:`~napari_mems_kin.results.result.Result`) decided.

    Returns
    -------
    list of Decision
        The mode and why; the bodies (or device and references); the substrate; then the
        implausible results, each with the control that decides it.
    """
    summary = result.summary
    lines = []
    mode = summary.get("mode", "actuator")
    reason = summary.get("mode_reason")
    bodies = getattr(result, "bodies", None)
    if reason and bodies is not None and len(bodies):
        reason = reason.split(" (")[0]  # the bodies' tests follow on their own line
    lines.append(Decision(f"mode: {mode}" + (f" ({reason})" if reason else "") + "; {mode} decides"))
    if bodies is not None and len(bodies):
        parts = []
        for row in bodies.itertuples():
            part = f"{row.body}: {row.role}, {_count(int(row.particles), 'particle')}"
            if isinstance(row.p_value, float) and math.isfinite(row.p_value):
                part += f", {row.test} p = {row.p_value:.2g}"
            parts.append(part)
        lines.append(Decision(f"{_count(len(bodies), 'rigid body')}: " + "; ".join(parts)))
    elif mode != "stability":
        lines.append(
            Decision(
                f"device: {_count(summary.get('n_device_particles', 0), 'particle')}; references: "
                f"{_count(summary.get('n_reference_particles', 0), 'particle')}"
            )
        )
    substrate = summary.get("substrate")
    if mode != "stability":
        if substrate:
            lines.append(Decision(f"substrate: {substrate} (the device is measured against it); {{substrate}} decides"))
        elif summary.get("n_reference_particles", 0):
            lines.append(Decision("substrate: the reference particles; {reference_rois} decides"))
        else:
            lines.append(
                Decision(
                    "substrate: none: the poses are in the camera's frame, with the stage's drift; "
                    "draw {reference_rois} to remove it"
                )
            )
    lines.extend(_implausible(result, mode))
    return lines


def _implausible(result, mode: str) -> list[Decision]:
    summary = result.summary
    out = []
    if mode != "stability" and summary.get("n_device_particles") == 1:
        out.append(
            Decision(
                "the device has one particle: its rotation is not measured; draw {device_roi} around more particles",
                True,
            )
        )
    for message in result.messages:
        if message.startswith("the references turn significantly"):
            out.append(Decision(f"{message}; if the references are on the substrate, check {{reference_rois}}", True))
    bodies = getattr(result, "bodies", None)
    device = summary.get("device_body")
    if bodies is not None and len(bodies) and mode != "stability":
        others = bodies[(bodies["role"] == "moving") & (bodies["body"] != device)]
        for row in others.itertuples():
            out.append(
                Decision(
                    f"a second body moves: {row.body} ({_count(int(row.particles), 'particle')}, {row.test} p = "
                    f"{row.p_value:.2g}); select it in the Bodies table, or name it with {{bodies}}",
                    True,
                )
            )
    consistency = summary.get("rest_pair_consistency") or ""
    if "exceeds" in consistency or "is below" in consistency:
        out.append(Decision(f"rest pairs: {consistency}", True))
    return out


def implausible(result) -> list[str]:
    """The texts of the implausible decisions of ``result`` (empty when it is plausible)."""
    return [line.text for line in decisions(result) if line.implausible]
