"""The built-in scenarios (``fleet scenarios``): the paper's experiments and the project's own, one
TOML file each, read with ``importlib.resources``."""
