"""Autopilot facts on the MAVLink wire: PX4's and ArduPilot's flight modes, setpoint masks.

A leaf module of protocol facts, imported by the real driver (``agents.drivers.mavlink``)
and by the emulator it is tested against (``sim.autopilot``), so that neither depends on
the other. From PX4's source (its custom-mode layout and offboard rules) and ArduPilot's mode numbers.

PX4 puts its mode in HEARTBEAT's ``custom_mode`` as ``main << 16 | sub << 24``: OFFBOARD is
main mode 6; AUTO is main mode 4 with the sub modes TAKEOFF 2, LOITER 3 ("Hold"), RTL 5 and
LAND 6. ArduPilot's HEARTBEAT carries the plain mode number: GUIDED is 4 on Copter and 15
on Rover.
"""

from __future__ import annotations

MAIN_AUTO, MAIN_OFFBOARD = 4, 6
"""PX4 main modes."""
SUB_TAKEOFF, SUB_LOITER, SUB_RTL, SUB_LAND = 2, 3, 5, 6
"""PX4 sub modes of AUTO."""

ARDUPILOT_GUIDED = {"quad": 4, "rover": 15}
"""ArduPilot's GUIDED mode number per vehicle (Copter, Rover)."""

POSITION_MASK, POSITION_YAW_MASK = 3576, 2552
"""SET_POSITION_TARGET_LOCAL_NED type masks: position only, position and yaw."""
POSITION_MASKS = (POSITION_MASK, POSITION_YAW_MASK)
"""The type masks PX4 takes as position (+ yaw) setpoints."""


def px4_custom_mode(main: int, sub: int = 0) -> int:
    """PX4's HEARTBEAT custom_mode for a main and sub mode."""
    return (main << 16) | (sub << 24)


def px4_mode_of(custom_mode: int) -> tuple[int, int]:
    """(main, sub) of a PX4 custom_mode."""
    return (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
