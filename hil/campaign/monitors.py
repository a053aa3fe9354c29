"""The controller health monitor's checks as the fault matrix names them, with their confirmation times."""

from __future__ import annotations

# The monitor behind each reason of hil.runtime.health, with the check's feedback group (its rate sets the
# confirmation time: implausible_count checks, each on a fresh frame of that group).
_MONITORS: tuple[tuple[str, str, str], ...] = (
    ("no valid feedback", "feedback timeout", ""),
    ("implausible: position/angle/force disagree", "kinematic vote x = r theta + F/K", "position"),
    ("implausible: force and pressure disagree", "load path F = A P", "pressure"),
    ("implausible: spool does not follow the current", "servo valve: spool within k i", "spool"),
    ("actuator reports low supply pressure", "actuator status: supply low", "spool"),
    ("actuator reports fail-safe", "actuator status: fail-safe", "force"),
    ("actuator stays in fail-safe", "actuator status: fail-safe", "force"),
)


def confirmation_ticks(monitor_group: str, *, status: bool = False, control_period_s: float = 1e-3) -> int:
    """Ticks a monitor needs to confirm a fault once its check fails on every frame: the feedback timeout's
    ``timeout_ticks`` (no group), one frame of the group for a status flag, else ``implausible_count`` frames of
    the check's feedback group (periods from the DBC schedule)."""
    from hil.runtime.health import HealthSettings
    from hil.wire.schedule import feedback_period_ticks

    s = HealthSettings()
    if not monitor_group:
        return s.timeout_ticks
    period = feedback_period_ticks(control_period_s)[monitor_group]
    return period if status else s.implausible_count * period


def _monitor(reason: str) -> tuple[str, int | None]:
    """(monitor name, confirmation ticks) of a ``"channel N: <health event reason>"``."""
    text = reason.partition(": ")[2]
    for prefix, name, group in _MONITORS:
        if text.startswith(prefix):
            return name, confirmation_ticks(group, status=name.startswith("actuator status"))
    return text or "-", None


__all__ = ["confirmation_ticks"]
