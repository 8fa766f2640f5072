"""The graph's message authentication (wtp_sim.interface.auth) without ROS: MACs, sequences, key files."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from wtp_sim.interface import auth


class Message:
    """Stands in for a generated message: its fields (JSON text here), a sequence and a 32-byte mac."""

    def __init__(self, **fields) -> None:
        self.fields = dict(fields)
        self.sequence = 0
        self.mac = np.zeros(auth.MAC_BYTES, np.uint8)

    @classmethod
    def get_fields_and_field_types(cls) -> dict[str, str]:
        return {"text": "string", "sequence": "uint64", "mac": "uint8[32]"}

    @property
    def text(self) -> str:
        return json.dumps(self.fields, sort_keys=True)


class Clock:
    def __init__(self) -> None:
        self.now = 10**18

    def __call__(self) -> int:
        return self.now


@pytest.fixture
def pair():
    key, clock = os.urandom(auth.KEY_BYTES), Clock()
    return auth.Authenticator(key, clock), auth.Authenticator(key, clock), clock


def test_a_signed_message_passes_once_and_its_replay_and_any_change_are_refused(pair):
    sender, receiver, clock = pair
    first = sender.sign(Message(episode=3, step=1, action=[0.0]))
    assert first.mac.any() and receiver.check(first, "reactive") == ""
    assert receiver.check(first, "reactive") == "replayed"  # the same message again
    changed = sender.sign(Message(episode=3, step=2, action=[1.0]))
    changed.fields["action"] = [2.0]  # altered after signing
    assert receiver.check(changed, "reactive") == "forged"
    unsigned = Message(episode=3, step=2, action=[1.0])
    unsigned.sequence = clock.now + 5
    assert receiver.check(unsigned, "reactive") == "forged"
    later = sender.sign(Message(episode=3, step=3))
    assert receiver.check(later, "reactive") == ""
    assert receiver.refused == {"replayed": 1, "forged": 2} and receiver.refused_total == 3
    assert receiver.summary() == "2 forged, 1 replayed"


def test_streams_are_independent_and_sequences_increase_even_with_a_stopped_clock(pair):
    sender, receiver, _ = pair
    a, b = sender.sign(Message(n=1)), sender.sign(Message(n=2))
    assert b.sequence == a.sequence + 1  # the clock did not move
    assert receiver.check(b, "plan") == "" and receiver.check(a, "observation") == ""  # other stream
    assert receiver.check(a, "plan") == "replayed"  # older than the last on its stream


def test_a_capture_replayed_to_a_restarted_receiver_is_stale(pair):
    sender, _, clock = pair
    captured = sender.sign(Message(n=1))
    clock.now += auth.FRESHNESS_NS + 1
    restarted = auth.Authenticator(sender.key, clock)  # forgot every stream's last sequence
    assert restarted.check(captured, "reactive") == "stale"


def test_a_response_must_answer_its_request(pair):
    client, server, _ = pair
    request = client.sign(Message(horizon=4))
    assert server.check(request, "plan") == ""
    response = server.sign(Message(actions=[1, 2]), sequence=request.sequence)
    assert client.check(response, None, answers=request.sequence) == ""
    assert client.check(response, None, answers=request.sequence + 1) == "replayed"  # an old answer
    other_key = auth.Authenticator(os.urandom(auth.KEY_BYTES))
    assert client.check(other_key.sign(Message(actions=[1]), sequence=7), None, answers=7) == "forged"


def test_without_a_key_nothing_is_signed_and_everything_passes():
    open_ = auth.Authenticator(None)
    msg = open_.sign(Message(n=1))
    assert not msg.mac.any() and msg.sequence == 0 and open_.check(msg, "x") == "" and not open_.enabled


def test_key_files_are_private_and_hold_a_key(tmp_path, monkeypatch):
    path = auth.create_key_file(tmp_path)
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and len(auth.read_key_file(path)) == auth.KEY_BYTES
    with pytest.raises(FileExistsError):
        auth.create_key_file(tmp_path)  # never overwritten
    monkeypatch.setenv(auth.KEY_FILE_ENV, str(path))
    assert auth.key_from_environment() == auth.read_key_file(path)
    monkeypatch.delenv(auth.KEY_FILE_ENV)
    assert auth.key_from_environment() is None
    path.chmod(0o644)
    with pytest.raises(auth.KeyFileError, match="readable by no one else.*chmod 600"):
        auth.read_key_file(path)
    bad = tmp_path / "bad.key"
    bad.write_text("not hex")
    bad.chmod(0o600)
    with pytest.raises(auth.KeyFileError, match="64 hex digits"):
        auth.read_key_file(bad)
    with pytest.raises(auth.KeyFileError, match="cannot be read"):
        auth.read_key_file(tmp_path / "missing.key")


def test_the_canonical_encoding_tells_apart_what_a_mac_must():
    class Point:
        def __init__(self, x, tags) -> None:
            self.x, self.tags = x, tags

        @classmethod
        def get_fields_and_field_types(cls):
            return {"x": "float64", "tags": "string[]"}

    assert auth.canonical(Point(1.0, ["a", "b"])) == auth.canonical(Point(1.0, ["a", "b"]))
    encodings = {
        auth.canonical(p) for p in (Point(1.0, ["ab"]), Point(1.0, ["a", "b"]), Point(1.0, ["a"]), Point(2.0, ["ab"]))
    }
    assert len(encodings) == 4
    with pytest.raises(TypeError, match="cannot encode a set"):
        auth.canonical(Point(1.0, {"a"}))


class Pair:
    """Stands in for a message with two strings and a float vector (rclpy's slots, as generated classes have)."""

    __slots__ = ("_first", "_second", "_values", "sequence", "mac")

    def __init__(self, first: str, second: str, values=()) -> None:
        self._first, self._second, self._values = first, second, np.asarray(values, np.float64)
        self.sequence, self.mac = 0, np.zeros(auth.MAC_BYTES, np.uint8)

    @classmethod
    def get_fields_and_field_types(cls) -> dict[str, str]:
        return {"first": "string", "second": "string", "values": "sequence<double>", "sequence": "uint64"}


class Twin(Pair):
    """Another type with the same fields."""

    __slots__ = ()


def test_variable_size_fields_cannot_trade_bytes_and_the_type_is_in_the_mac(pair):
    sender, receiver, _ = pair
    encodings = {
        auth.canonical(m)
        for m in (Pair("ab", ""), Pair("a", "b"), Pair("", "ab"), Pair("a", "b", [0.0]), Pair("a", "b", [0.0, 0.0]))
    }
    assert len(encodings) == 5
    assert auth.canonical(Pair("a", "b", [1.5])) == auth.canonical(Pair("a", "b", [1.5]))
    signed = sender.sign(Pair("a", "b"))
    twin = Twin("a", "b")
    twin.sequence, twin.mac = signed.sequence, signed.mac
    assert auth.canonical(twin) == auth.canonical(signed)
    assert receiver.check(twin, "pairs") == "forged" and receiver.check(signed, "pairs") == ""


def test_a_value_of_another_kind_than_its_field_cannot_be_signed():
    with pytest.raises(TypeError, match="cannot encode"):
        auth.canonical(Pair(1.0, "b"))  # a float where a string belongs
    text = Pair("a", "b")
    text._values = "not numbers"
    with pytest.raises(TypeError, match="cannot encode a str field"):
        auth.canonical(text)
    bad = Message(n=1)
    bad.sequence = "7"
    with pytest.raises(TypeError, match="cannot encode"):
        auth.canonical(bad)
