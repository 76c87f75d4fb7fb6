"""The experiments' bad input, for the command's entry point (exit 2) without importing Dask."""


class SweepError(ValueError):
    """A bad sweep or search-space file; the message names the field first."""


class ClusterError(Exception):
    """The cluster named cannot be used (``--scheduler`` unreachable, or no worker joins it)."""
