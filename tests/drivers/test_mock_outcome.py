"""The episode outcome lm-run --mock reads from the mock's ``sim/info`` (drivers/mock.py
``read_outcome``): the mock's own replies pass, and any other bytes, or one field changed to what it
must not be, are refused with ValueError naming the problem, never another exception."""

import json
import re

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from drivers.mock import OUTCOME_FIELDS, read_outcome
from sim.mock_episodes import EpisodeLog, start_list
from sim.world import load_world
from tests.wire_payloads import json_values, shapes

pytestmark = pytest.mark.usefixtures("ieee_floats")  # hypothesis needs IEEE floats (tests/conftest.py)

GOAL = (0.0, 0.2, -2.2)
LOG = EpisodeLog(start_list(load_world("map5"), GOAL, (1.0, 25.0, -135.0), None, repeat=False), GOAL, "MAP 5", "blue chair")
GOOD = LOG.outcome((0.1, 0.25, -2.1))
def fuzz(examples: int):
    return settings(derandomize=True, database=None, max_examples=examples, deadline=None,
                    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def reply(outcome) -> bytes:
    return json.dumps({"world": "MAP 5", "pose": [0, 0, 0], "outcome": outcome}).encode()


def test_the_mocks_own_outcome_is_read_as_it_was_sent():
    assert read_outcome(reply(GOOD)) == json.loads(json.dumps(GOOD))


@pytest.mark.parametrize("change, says", [
    ({"translation_m": -1.0}, "translation_m is -1.0, outside [0, 10000]"),
    ({"rotation_deg": 200.0}, "rotation_deg is 200.0, outside [-180, 180]"),
    ({"episode": 2.5}, "episode is '2.5', not an integer"),
    ({"relaxed": "yes"}, "relaxed is 'yes', not true or false"),
    ({"strict_limits": [0.2]}, "strict_limits is not [metres, degrees]"),
    ({"relaxed_limits": [0.3, "ten"]}, "relaxed_limits is 'ten', not a finite number"),
    ({"start": "behind"}, "names no start"),
])
def test_a_field_it_must_not_have_is_named(change, says):
    with pytest.raises(ValueError, match=re.escape(says)):
        read_outcome(reply({**GOOD, **change}))


def test_a_reply_without_an_outcome_says_the_mock_may_be_older():
    with pytest.raises(ValueError, match="no outcome: is it an older lm-mock-robot"):
        read_outcome(json.dumps({"world": "MAP 5"}).encode())


@st.composite
def mutated(draw) -> bytes:
    """The mock's outcome with one field removed or given any JSON value."""
    outcome = dict(GOOD)
    field = draw(st.sampled_from(sorted(outcome)))
    if draw(st.booleans()):
        del outcome[field]
    else:
        outcome[field] = draw(json_values)
    return reply(outcome)


def read_or_refuse(payload: bytes) -> None:
    try:
        outcome = read_outcome(payload)
    except ValueError:
        return
    # what passes is an outcome lm-run can print: every field of the schema, in its range
    assert set(OUTCOME_FIELDS) <= set(outcome) and isinstance(outcome["relaxed"], bool)


@fuzz(100)
@given(st.one_of(shapes, mutated()))
def test_no_payload_raises_anything_but_a_value_error(payload):
    read_or_refuse(payload)


@pytest.mark.slow
@fuzz(2000)
@given(st.one_of(shapes, mutated()))
def test_two_thousand_payloads_raise_nothing_but_a_value_error(payload):
    read_or_refuse(payload)
