"""This firmware's MAVLink custom modes (HEARTBEAT.custom_mode, MAV_CMD_DO_SET_MODE param2): the
vehicle and every ground-station client of this project read them from here."""

from __future__ import annotations

MODE_HOLD = 0  # armed, wheels held at zero, the law does not run
MODE_FORMATION = 1  # the scenario's law runs; the leader drives its mission
MODE_GUIDED = 2  # the leader drives to the ground station's goal (SET_POSITION_TARGET_LOCAL_NED)
MODES = {MODE_HOLD: "HOLD", MODE_FORMATION: "FORMATION", MODE_GUIDED: "GUIDED"}
MODE_NUMBERS = {name.lower(): number for number, name in MODES.items()}  # "hold" -> 0, as typed
