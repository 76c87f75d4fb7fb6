"""robot_sim: the hardware of the fleet, simulated — motors, encoders, range sensor, pose fix,
and the world's ground truth. Never imports ``firmware``: it speaks the wire contracts instead."""
