"""Notes that describe the run that was made.

A note that quotes measurements says at which config values they were taken (``Note.measured_at``,
dotted keys of the run's config). ``run_notes`` keeps a note's text only when the run has those values;
otherwise the note says which values differ, so a run's ``notes`` never describe a run it is not.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Dict

_MISSING = object()


@dataclass(frozen=True)
class Note:
    text: str
    measured_at: Dict[str, Any] = field(default_factory=dict)   # dotted config key -> the value measured at


def lookup(cfg, key: str):
    """``cfg``'s value at a dotted ``key`` (attributes or mapping keys); ``_MISSING`` if absent."""
    node = cfg
    for part in key.split("."):
        if isinstance(node, dict) or hasattr(node, "keys") and not hasattr(node, "__dataclass_fields__"):
            node = node[part] if part in node else _MISSING
        else:
            node = getattr(node, part, _MISSING)
        if node is _MISSING:
            return _MISSING
    return node


def _same(a, b) -> bool:
    if isinstance(a, (list, tuple)) or isinstance(b, (list, tuple)):
        return isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)) and len(a) == len(b) and \
            all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, (int, float)) and isinstance(b, (int, float)) and not isinstance(a, bool):
        return float(a) == float(b)
    return a == b


def run_notes(cfg, notes: Dict[str, Note]) -> Dict[str, str]:
    """Each note's text if ``cfg`` has every value it was measured at, else a line naming the differences."""
    out = {}
    for name, note in notes.items():
        differ = {k: (v, lookup(cfg, k)) for k, v in note.measured_at.items() if not _same(lookup(cfg, k), v)}
        if not differ:
            out[name] = note.text
        else:
            diffs = ", ".join(f"{k} = {'(absent)' if got is _MISSING else repr(got)} (measured at {want!r})"
                              for k, (want, got) in differ.items())
            out[name] = f"Not measured on this run's config: {diffs}; the measurement this note quotes does not apply."
    return out
