"""A cheaper constructor for the frozen dataclasses the loop builds every tick.

A frozen dataclass's generated ``__init__`` stores each field through ``object.__setattr__``
(its own ``__setattr__`` refuses), a lookup and a call per field: about 4.5 µs for a
nine-field ``RobotState`` on this project's machines, and a robot's tick builds a dozen such
records. ``quick_init`` gives the class an ``__init__`` that writes the instance's ``__dict__``
in one step: the same fields, defaults and default factories, the same positional and keyword
signature; everything else the dataclass generated (equality, hash, repr, the refusal to be
assigned to, ``dataclasses.replace``) is untouched.
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar, cast

T = TypeVar("T")


class _Factory:
    """The sentinel default of a field with a default factory; shown as dataclasses shows it."""

    def __repr__(self) -> str:
        return "<factory>"


_FACTORY = _Factory()


def quick_init(cls: type[T]) -> type[T]:
    """Replace a frozen dataclass's ``__init__`` (apply above ``@dataclass(frozen=True)``)."""
    params = getattr(cls, "__dataclass_params__", None)
    if params is None or not params.frozen:
        raise TypeError(f"{cls.__name__}: quick_init is for frozen dataclasses")
    if "__slots__" in cls.__dict__ or hasattr(cls, "__post_init__"):
        raise TypeError(f"{cls.__name__}: quick_init needs a __dict__ and no __post_init__")
    every = dataclasses.fields(cast(Any, cls))  # a dataclass: its params were checked above
    fields = [f for f in every if f.init]
    if any(f.kw_only for f in fields) or len(fields) != len(every):
        raise TypeError(f"{cls.__name__}: quick_init takes only positional init fields")
    env: dict[str, Any] = {"_FACTORY": _FACTORY}
    args, lines = [], []
    for f in fields:
        if f.default is not dataclasses.MISSING:
            env[f"_d_{f.name}"] = f.default
            args.append(f"{f.name}=_d_{f.name}")
        elif f.default_factory is not dataclasses.MISSING:
            # as dataclasses does: a sentinel default, the factory called per instance
            env[f"_f_{f.name}"] = f.default_factory
            args.append(f"{f.name}=_FACTORY")
            lines.append(f" if {f.name} is _FACTORY: {f.name} = _f_{f.name}()")
        else:
            args.append(f.name)
    store = ", ".join(f"{f.name!r}: {f.name}" for f in fields)
    src = f"def __init__(self, {', '.join(args)}):\n" + "\n".join(lines) + f"\n self.__dict__.update({{{store}}})\n"
    exec(src, env)  # noqa: S102 -- generated from the class's own field names, as dataclasses does
    init = env["__init__"]
    init.__qualname__ = f"{cls.__qualname__}.__init__"
    init.__doc__ = cls.__init__.__doc__
    init.__annotations__ = dict(cls.__init__.__annotations__)
    cls.__init__ = init  # type: ignore[method-assign]
    return cls
