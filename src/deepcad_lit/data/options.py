"""One place for a DataModule option group's defaults: the given keys over the defaults, an
unknown key refused with the keys there are."""

from __future__ import annotations

from typing import Any, Mapping


def with_defaults(defaults: Mapping[str, Any], given: Mapping, what: str) -> dict[str, Any]:
    """``defaults`` updated by ``given``; ValueError naming ``what`` (e.g. "data.mix options")
    and the known keys where ``given`` has another."""
    opts = dict(defaults)
    unknown = set(given) - set(opts)
    if unknown:
        raise ValueError(f"unknown {what} {sorted(unknown)}; expected some of {sorted(opts)}")
    opts.update(given)
    return opts
