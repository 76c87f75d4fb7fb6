"""The scenario: what a run is — robots, their laws and gains, the communication digraph, the
network's impairments, obstacles, faults — as a TOML file (``schema``), the paper's experiments as
built-ins (``builtins/``), fleets of any size generated on demand (``generated``), and the pieces
both engines are made of (``build``: firmware configs, robot_sim's spec). The lowest layer of the
bench: it imports nothing else of ``hil``. The schema's public names are re-exported here, so
``scenario.load("square")`` reads as it should."""

from hil.scenario.schema import (
    Scenario,
    ScenarioError,
    builtin_names,
    document,
    load,
    parse,
    portable,
    with_duration,
    with_network,
    without_safety,
)

__all__ = [
    "Scenario",
    "ScenarioError",
    "builtin_names",
    "document",
    "load",
    "parse",
    "portable",
    "with_duration",
    "with_network",
    "without_safety",
]
