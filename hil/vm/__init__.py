"""SocketCAN where this kernel has none: a QEMU VM (virtme-ng) booted with vcan, in which the bench
runs its CAN tests and ``fleet run --vm`` (``qemu``)."""
