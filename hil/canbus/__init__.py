"""CAN for the bench: the transports (``buses``: SocketCAN vcan or the ``cfloop`` loopback backend
of ``loopback``), the listener process that logs every frame in candump format (``listener``,
``monitor``), what a frame means by the drive's EDS (``decode``), and CAN over UDP between hosts
(``gateway``, cannelloni's format)."""
