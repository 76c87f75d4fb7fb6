"""The bench's ground station: a pymavlink client (``client``) that sees, tunes and commands the
fleet over MAVLink 2 as QGroundControl or MAVProxy would (``fleet gcs`` is its terminal face)."""
