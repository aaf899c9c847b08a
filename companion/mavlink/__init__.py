"""The companion's MAVLink link to the flight controller (pymavlink, project dialect)."""
