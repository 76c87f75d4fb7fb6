"""canopen Networks on python-can's in-process ``virtual`` bus, for tests of a drive or a master
without processes."""

import canopen

# canopen's notifier thread waits up to NOTIFIER_CYCLE (1 s by default) in each bus read, and
# disconnect() waits for that read to end: 1 s per network, 2 s of every test with a drive and a
# master. The tests send nothing that needs the longer wait.
NOTIFIER_CYCLE_S = 0.05


def virtual_network(channel: str) -> canopen.Network:
    """A connected Network on the virtual bus ``channel`` (every network on a channel hears the others)."""
    net = canopen.Network()
    net.NOTIFIER_CYCLE = NOTIFIER_CYCLE_S
    net.connect(interface="virtual", channel=channel)
    return net
