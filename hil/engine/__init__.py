"""The reference engine and what judges a run: ``reference`` runs every robot's firmware tick on
robot_sim's physics in one process (no buses, exact and fast); ``recording`` is a run's
trajectories whichever engine made them; ``metrics``, ``fates`` and ``fidelity`` judge one (and a
HIL run against its reference); ``report``, ``plots`` and ``layout`` write what a user reads and
views; ``reproduce`` runs the paper's experiments. Imports only ``hil.scenario`` of the bench."""
