"""A run's record: the recorder process (``recorder``) that follows the run directory as the
processes write it (``follower``, ``run_files``) and writes ``run.mcap`` with Foxglove's schemas
(``run_mcap``: channels, schemas, time), and reading recordings back (``mcap_read``, ``replay``:
animations)."""
