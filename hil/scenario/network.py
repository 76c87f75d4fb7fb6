"""A scenario's ``[network]``: the simulated radio on the neighbour exchange (firmware.io.radio) —
every link's loss, delay and jitter, links of their own, a radio range, planned partitions."""

from __future__ import annotations

from typing import Any

from firmware.io.radio import LinkQuality, NetworkModel, Partition, RadioRange
from hil.scenario.checks import array, fail, integer, num, table

LINK_KEYS = {"loss", "delay_ms", "jitter_ms"}


def quality(d: dict[str, Any], path: str, base: LinkQuality) -> LinkQuality:
    loss = num(d["loss"], f"{path}.loss", 0.0, 1.0) if "loss" in d else base.loss
    delay = num(d["delay_ms"], f"{path}.delay_ms", 0.0, 1e6) / 1e3 if "delay_ms" in d else base.delay_s
    jitter = num(d["jitter_ms"], f"{path}.jitter_ms", 0.0, 1e6) / 1e3 if "jitter_ms" in d else base.jitter_s
    return LinkQuality(loss, delay, jitter)


PARTITION_MODES = ("radio", "link")  # link: a host's radio veth taken down (fleet run --hosts)


def network(d: Any, ids: set[int]) -> NetworkModel:
    """[network]: the simulated radio between the firmwares (firmware.io.radio)."""
    d = table(d, "network", LINK_KEYS | {"seed", "links", "radio", "partitions"})
    seed = integer(d.get("seed", 0), "network.seed")
    default = quality(d, "network", LinkQuality())
    links: dict[tuple[int, int], LinkQuality] = {}
    for k, raw in enumerate(array(d.get("links", []), "network.links")):
        p = f"network.links[{k}]"
        e = table(raw, p, LINK_KEYS | {"from", "to"}, {"from", "to"})
        a, b = integer(e["from"], f"{p}.from"), integer(e["to"], f"{p}.to")
        for key, node in (("from", a), ("to", b)):
            if node not in ids:
                raise fail(f"{p}.{key}", f"no robot with id {node}")
        if a == b or (a, b) in links:
            raise fail(p, f"a link {a} -> {b} between two robots, once")
        links[(a, b)] = quality(e, p, default)
    radio = None
    if "radio" in d:
        r = table(d["radio"], "network.radio", {"range_m", "near_m"}, {"range_m"})
        rng = num(r["range_m"], "network.radio.range_m", 0.0, 1e6, strict_low=True)
        near = num(r.get("near_m", 0.0), "network.radio.near_m", 0.0, rng)
        if near >= rng:
            raise fail("network.radio.near_m", f"must be below range_m ({rng})")
        radio = RadioRange(rng, near)
    parts = []
    for k, raw in enumerate(array(d.get("partitions", []), "network.partitions")):
        p = f"network.partitions[{k}]"
        e = table(raw, p, {"start_s", "end_s", "groups", "mode"}, {"start_s", "end_s", "groups"})
        mode = e.get("mode", "radio")
        if mode not in PARTITION_MODES:
            raise fail(f"{p}.mode", f"one of {', '.join(PARTITION_MODES)}, got {mode!r}")
        start, end = num(e["start_s"], f"{p}.start_s", 0.0), num(e["end_s"], f"{p}.end_s", 0.0)
        if end <= start:
            raise fail(f"{p}.end_s", f"must be after start_s ({start})")
        groups, seen = [], set()
        for g_k, g in enumerate(array(e["groups"], f"{p}.groups")):
            members = [integer(x, f"{p}.groups[{g_k}]") for x in array(g, f"{p}.groups[{g_k}]")]
            for rid in members:
                if rid not in ids:
                    raise fail(f"{p}.groups[{g_k}]", f"no robot with id {rid}")
                if rid in seen:
                    raise fail(f"{p}.groups[{g_k}]", f"robot {rid} is in two groups")
                seen.add(rid)
            groups.append(frozenset(members))
        parts.append(Partition(start, end, tuple(groups), mode))
    return NetworkModel(seed, default, links, radio, tuple(parts))
