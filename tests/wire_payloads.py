"""Hypothesis strategies of what may arrive on the Zenoh link's topics: random bytes and JSON,
and commands one mutation away from well-formed (a field missing, of another type, not finite,
huge, out of range, nested, or the whole message oversized, deep or replayed).

None of them may be accepted: ``adversarial_commands`` never draws a well-formed, fresh command.
"""

from __future__ import annotations

import json
import math

from hypothesis import strategies as st

from drivers.zenoh_link import COMMAND_FIELDS, MAX_JSON_DEPTH, MAX_MESSAGE_BYTES

#: The wall clock the commands are judged against (the tests pass it as "now").
NOW_S = 1_800_000_000.0

json_scalars = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                         st.floats(allow_nan=False, allow_infinity=False), st.text(max_size=20))
json_values = st.recursive(json_scalars, lambda inner: st.one_of(st.lists(inner, max_size=4),
                                                                  st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                           max_leaves=20)


def well_formed(now_s: float = NOW_S) -> dict:
    return {"mode": "velocity", "x": 0.1, "y": 0.0, "yaw": 0.0, "ttl": 0.5, "seq": 7, "stamp": now_s}


def _raw(text: str) -> bytes:
    return text.encode("utf-8", errors="surrogatepass")


def _mutated_field(field: str):
    """A value ``field`` must not have."""
    rule = COMMAND_FIELDS[field]
    if rule.kind is str:
        return st.one_of(st.text(max_size=12).filter(lambda v: v not in rule.choices), json_values.filter(lambda v: not isinstance(v, str)))
    out = [st.sampled_from(["NaN", "Infinity", "-Infinity", "1e400", "-1e400", "9" * 400, "[[[[1]]]]", '"0.1"', "true", "null"])]
    if math.isfinite(rule.high):
        out.append(st.floats(float(rule.high), 1e300, exclude_min=True).map(repr))
    if math.isfinite(rule.low):
        out.append(st.floats(-1e300, float(rule.low), exclude_max=True).map(repr))
    if rule.kind is int:
        out.append(st.floats(-1e6, 1e6).filter(lambda v: not v.is_integer()).map(repr))
    return st.one_of(out)


@st.composite
def mutated_command(draw) -> bytes:
    """A well-formed command with one field missing or given a value it must not have."""
    message = well_formed()
    field = draw(st.sampled_from(sorted(COMMAND_FIELDS)))
    if draw(st.booleans()):
        del message[field]
        return json.dumps(message).encode()
    value = draw(_mutated_field(field))
    if COMMAND_FIELDS[field].kind is str:
        message[field] = value
        return json.dumps(message).encode()
    text = json.dumps({**message, field: "@@"}).replace('"@@"', value)  # raw JSON: NaN, 1e400, 400 digits
    return text.encode()


@st.composite
def stale_or_too_far(draw) -> bytes:
    """Well-formed but not to be obeyed: expired, stamped far ahead, or a TTL over the horizon (a
    command above the speed ceilings is scaled down, not refused: drivers/base.py)."""
    message = well_formed()
    kind = draw(st.sampled_from(["expired", "ahead", "ttl"]))
    if kind == "expired":
        message["stamp"] = NOW_S - draw(st.floats(1.0, 1e6))
    elif kind == "ahead":
        message["stamp"] = NOW_S + draw(st.floats(10.0, 1e6))
    else:
        message["ttl"] = draw(st.floats(10.0, 60.0))
    return json.dumps(message).encode()


shapes = st.one_of(
    st.binary(max_size=256),
    st.binary(min_size=MAX_MESSAGE_BYTES + 1, max_size=MAX_MESSAGE_BYTES + 64),
    json_values.map(lambda v: json.dumps(v).encode()),
    st.integers(MAX_JSON_DEPTH + 1, 3000).map(lambda n: ("[" * n + "]" * n).encode()),
    st.integers(MAX_JSON_DEPTH + 1, 1000).map(lambda n: ('{"a":' * n + "1" + "}" * n).encode()),
    st.text(max_size=64).map(_raw),
)

#: Everything a command topic must drop.
adversarial_commands = st.one_of(shapes, mutated_command(), stale_or_too_far())
#: Everything a fault topic may be sent (faults are a test hook: ``die`` is obeyed on purpose).
fault_payloads = st.one_of(
    shapes,
    st.sampled_from(["delay:nan", "delay:inf", "delay:-1", "delay:1e400", "delay:" + "9" * 400, "drop_camera:" + "x" * 300,
                     "corrupt:nowhere", "reset:nan,0,0", "reset:1e400,0,0", "reset:", "reset:1,2", "clear:extra", "x" * 1000,
                     "drop_camera:left", "corrupt:front", "stop_publishing", "clear", "episode:3", "episode:-1",
                     "episode:1e9", "episode:nan", "episode:", "episode:" + "9" * 400, "episode:1000001"]).map(str.encode),
)
