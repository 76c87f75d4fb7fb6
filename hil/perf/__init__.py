"""Measurements of the bench, each a ``fleet`` command: loop timing (``timing``, ``jitter``),
scaling (``scale_bench``), soaks (``soak``), floods (``flood``, ``flood_bench``), what a message
costs (``message_costs``), plain against secure zenoh (``security_bench``), and formation error
over network impairments (``network_table``)."""
