"""The ``fleet`` command: its parser and commands (``main``), the terminal's tables and progress
(``terminal``), and the terminal ground station (``gcs_cli``). The top layer: nothing in ``hil``
imports it."""
