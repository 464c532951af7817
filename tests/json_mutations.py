"""A JSON document a few edits from a valid one (hand-edited, truncated, from another tool's bug):
the hypothesis strategy that the file-format fuzz tests (label files, teacher manifests) share."""

from __future__ import annotations

import json

from hypothesis import strategies as st

from tests.wire_payloads import json_values


def paths_of(value, prefix=()):
    """Every place inside a JSON value, as a path of keys and indices."""
    yield prefix
    if isinstance(value, dict):
        for key, item in value.items():
            yield from paths_of(item, prefix + (key,))
    elif isinstance(value, list):
        for i, item in enumerate(value):
            yield from paths_of(item, prefix + (i,))


def alike(value):
    """Values of ``value``'s own JSON kind, the ones a hand edit or another tool's bug would give."""
    if isinstance(value, bool):
        return st.booleans()
    if isinstance(value, str):
        return st.one_of(st.sampled_from(["", "front", "back", "frames/", "frames/a-0123", "frames/a\nb", "/etc/passwd"]), st.text(max_size=12))
    if isinstance(value, (int, float)):
        return st.one_of(st.integers(-3, 10**6), st.floats(allow_nan=False, allow_infinity=False, width=32))
    if isinstance(value, list):
        return st.lists(st.one_of(st.sampled_from(["front", "left", "back"]), st.text(max_size=6)), max_size=4)
    return st.dictionaries(st.text(max_size=6), json_values, max_size=3)


@st.composite
def mutated(draw, valid: dict):
    """``valid`` with one to three places replaced by any JSON value, or removed."""
    value = json.loads(json.dumps(valid))
    for _ in range(draw(st.integers(1, 3))):
        places = [p for p in paths_of(value) if p]
        if not places:
            break
        place = draw(st.sampled_from(places))
        parent = value
        for key in place[:-1]:
            parent = parent[key]
        how = draw(st.sampled_from(["any", "alike", "remove"]))
        if how == "any":
            parent[place[-1]] = draw(json_values)
        elif how == "alike":  # a value of the same kind: another name, number, list of names
            parent[place[-1]] = draw(alike(parent[place[-1]]))
        elif isinstance(parent, dict):
            del parent[place[-1]]
        else:
            parent.pop(place[-1])
    return value
