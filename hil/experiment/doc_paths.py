"""Dotted paths into a scenario's document (the TOML as parsed): ``network.loss``,
``robots.2.gains.alpha`` (in ``robots`` a number is a robot's id, as everywhere in a scenario),
``robots.*.gains.alpha`` (every robot whose law has that gain), ``faults.0.at_s`` (in any other
array a number is a 0-based index). Setting a path makes the tables it names if they are missing
(``network.loss`` in a scenario with no ``[network]``); it never makes an array element."""

from __future__ import annotations

from typing import Any

from firmware.control.registry import laws


class PathError(ValueError):
    """A path that names nothing in the document."""


def _law_has(robot: dict[str, Any], rest: list[str]) -> bool:
    """``robots.*``: a gain is set only on the robots whose law has it."""
    if len(rest) == 2 and rest[0] == "gains":
        spec = laws().get(str(robot.get("controller")))
        return spec is not None and rest[1] in getattr(spec.gains, "__dataclass_fields__", {})
    return True


def _elements(arr: list[Any], key: str, seg: str, rest: list[str]) -> list[Any]:
    if key == "robots":
        if seg == "*":
            return [r for r in arr if isinstance(r, dict) and _law_has(r, rest)]
        found = [r for r in arr if isinstance(r, dict) and str(r.get("id")) == seg]
        if not found:
            raise PathError(f"no robot with id {seg}")
        return found
    if seg == "*":
        return list(arr)
    if not seg.isdigit() or int(seg) >= len(arr):
        raise PathError(f"{key} has {len(arr)} elements: no element {seg}")
    return [arr[int(seg)]]


def assign(doc: dict[str, Any], path: str, value: Any) -> int:
    """Set ``path`` to ``value`` in ``doc`` (in place); how many places it set (``*`` may set
    several). PathError if the path names nothing."""
    segs = path.split(".")
    if not path or any(not s for s in segs):
        raise PathError(f"{path!r} is not a dotted path")
    targets: list[tuple[dict[str, Any], list[str]]] = [(doc, segs)]
    done = 0
    while targets:
        node, rest = targets.pop()
        key, tail = rest[0], rest[1:]
        if not tail:
            node[key] = value
            done += 1
            continue
        child = node.get(key)
        if child is None:
            child = node[key] = {}
        if isinstance(child, list):
            if not tail[1:]:
                raise PathError(f"{'.'.join(segs[: len(segs) - len(tail)])} is an array: name a field of its element")
            for el in _elements(child, key, tail[0], tail[1:]):
                if not isinstance(el, dict):
                    raise PathError(f"{key}.{tail[0]} is not a table")
                targets.append((el, tail[1:]))
        elif isinstance(child, dict):
            targets.append((child, tail))
        else:
            raise PathError(f"{key} is a value ({child!r}), not a table")
    if done == 0:
        raise PathError("it matches no robot whose law has that field")
    return done
