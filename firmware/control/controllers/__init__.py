"""One module per control law (the scenario's ``controller``), each registered with
firmware.control.registry. ``_base`` holds what they share."""
