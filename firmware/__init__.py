"""consensus-fleet robot controller firmware.

Everything here is either a pure control law (explicit ``dt``, SI units, no I/O) or, in later
modules, the firmware process that runs those laws against real buses. ``firmware`` never imports
``robot_sim``: the two meet only on the wire.
"""
