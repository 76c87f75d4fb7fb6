"""hil: the bench around firmware and robot_sim — scenarios, the in-process reference engine,
reports, and the ``fleet`` command."""
