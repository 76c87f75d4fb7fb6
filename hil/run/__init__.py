"""The HIL run (``fleet run``): the process group of robot_sim, one firmware per robot, the CAN
listener, the recorder and the reaper (``fleet_run``, ``reaper``), supervised, with its planned
faults played and its report collected; what the processes cost (``resources``), how loaded the
host was (``host_load``), and whose a fault was (``attribution``)."""
