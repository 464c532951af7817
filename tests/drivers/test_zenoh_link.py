import json

import numpy as np
import pytest

from drivers.zenoh_link import CommandMessage, ZenohConfig, decode_frame, encode_frame, session_config


def test_raw_frames_round_trip_with_their_stamp_and_sequence():
    image = np.random.default_rng(0).integers(0, 256, (12, 16, 3), dtype=np.uint8)
    payload, attachment = encode_frame(image, seq=7, stamp_s=123.5)
    out, meta = decode_frame(payload, attachment)
    assert np.array_equal(out, image)
    assert (meta["seq"], meta["stamp"], meta["encoding"]) == (7, 123.5, "rgb8")


def test_greyscale_and_jpeg_frames_decode():
    grey = np.full((8, 8), 100, np.uint8)
    out, meta = decode_frame(*encode_frame(grey, 1, 0.0))
    assert out.shape == (8, 8) and meta["encoding"] == "mono8"
    rgb = np.zeros((16, 16, 3), np.uint8)
    rgb[..., 1] = 200
    out, meta = decode_frame(*encode_frame(rgb, 1, 0.0, encoding="jpeg", jpeg_quality=95))
    assert meta["encoding"] == "jpeg" and abs(int(out[..., 1].mean()) - 200) < 5 and out[..., 0].mean() < 10


@pytest.mark.parametrize("mangle, message", [
    (lambda p, a: (p[: len(p) // 2], a), "bytes"),
    (lambda p, a: (p, None), "no attachment"),
    (lambda p, a: (p, b"{}"), "bad frame attachment"),
    (lambda p, a: (b"not a jpeg", json.dumps({**json.loads(a), "encoding": "jpeg"}).encode()), "JPEG"),
])
def test_a_corrupt_frame_is_refused_with_the_reason(mangle, message):
    payload, attachment = encode_frame(np.zeros((4, 4, 3), np.uint8), 1, 0.0)
    with pytest.raises(ValueError, match=message):
        decode_frame(*mangle(payload, attachment))


def test_commands_carry_ttl_sequence_and_stamp():
    message = CommandMessage("velocity", 0.1, -0.2, 0.3, 0.6, 42, 99.0)
    assert CommandMessage.decode(message.encode()) == message


def test_the_session_stays_on_loopback_without_multicast():
    conf = json.loads(session_config(ZenohConfig()).get_json("scouting/multicast/enabled"))
    assert conf is False
    assert json.loads(session_config(ZenohConfig()).get_json("connect/endpoints")) == ["tcp/127.0.0.1:7448"]


@pytest.mark.parametrize("payload", [
    b"\xff\xfe not utf-8", b"not json", b"[1, 2, 3]", b'{"mode": "velocity"}',
    b'{"mode": "velocity", "x": "0.2", "y": 0, "yaw": 0, "ttl": 0.6, "seq": 1, "stamp": 1.0}',
    b'{"mode": "velocity", "x": NaN, "y": 0, "yaw": 0, "ttl": 0.6, "seq": 1, "stamp": 1.0}',
    b'{"mode": "velocity", "x": 0.2, "y": 0, "yaw": 0, "ttl": 0.6, "seq": 1, "stamp": Infinity}',
    b'{"mode": 3, "x": 0.2, "y": 0, "yaw": 0, "ttl": 0.6, "seq": 1.5, "stamp": 1.0}',
], ids=["bytes", "text", "list", "fields-missing", "string-number", "nan", "inf-stamp", "wrong-types"])
def test_a_malformed_command_message_is_a_value_error_naming_it(payload):
    with pytest.raises(ValueError, match="bad command message"):
        CommandMessage.decode(payload)


def test_any_frame_payload_and_attachment_decode_or_raise_value_error_only(ieee_floats):
    """The runtime side's reader of each camera topic, fed random payloads and attachments (random
    JSON, oversized, deep, huge numbers, sizes that lie): a frame, or ValueError; nothing else."""
    from hypothesis import HealthCheck, given, settings
    from hypothesis import strategies as st

    from tests.wire_payloads import json_values, shapes

    attachments = st.one_of(shapes, st.fixed_dictionaries(
        {"seq": json_values, "stamp": json_values, "width": st.integers(-5, 10**25) | json_values,
         "height": st.integers(-5, 10**25) | json_values, "encoding": st.sampled_from(["rgb8", "mono8", "jpeg", "x"])}
    ).map(lambda d: json.dumps(d).encode()))
    decoded = []

    @settings(derandomize=True, database=None, max_examples=250, deadline=None,
              suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
    @given(st.binary(max_size=300), st.none() | attachments)
    def read(payload, attachment):
        try:
            image, meta = decode_frame(payload, attachment)
        except ValueError:
            return
        assert image.shape[0] == meta["height"] and image.shape[1] == meta["width"]
        decoded.append(1)

    read()
