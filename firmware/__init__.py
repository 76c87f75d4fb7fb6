"""consensus-fleet robot controller firmware, by concern (docs/architecture.md):

- ``laws/``    pure control laws and geometry: explicit dt, SI units, no I/O, no clock
- ``control/`` the tick (pure), the law registry and one module per law, parameters with bounds
- ``io/``      the links to the robot's hardware and fleet: CANopen master, sensor link, zenoh
- ``gcs/``     the MAVLink ground-station vehicle: link and signing, commands, telemetry, missions
- ``runtime/`` the process: its config file, the clocks, statistics, real-time priority
- ``wire/``    contracts on the wire that only the firmware speaks (the neighbour state)

Start it with ``python -m firmware --config FILE``. ``firmware`` never imports ``robot_sim`` or
``hil``: the simulator meets it on the wire, the bench starts it as a process.
"""
