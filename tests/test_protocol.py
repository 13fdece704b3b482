"""Wire protocol: round trips, and strict rejection of anything malformed."""

import dataclasses
import math

import msgpack
import pytest
from hypothesis import given, settings, strategies as st

from swarm import protocol
from swarm.errors import InputError

coord = st.floats(-1e4, 1e4, allow_nan=False)
vec = st.tuples(coord, coord, coord)
# the same strings as from_regex(r"\A[A-Za-z0-9_-]{1,20}\Z"), a quarter of the fuzzers' CPU cheaper
ids = st.text(alphabet="ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789_-", min_size=1, max_size=20)
t = st.floats(0, 1e6, allow_nan=False)
seq = st.integers(0, 2**40)

MESSAGES = {
    protocol.VehicleState: st.builds(protocol.VehicleState, ids, st.sampled_from(protocol.VEHICLE_KINDS), t, vec,
                                     st.floats(-3.2, 3.2), st.sampled_from(protocol.VEHICLE_MODES),
                                     st.none() | seq, st.floats(0, 1e5), st.none() | st.floats(0, 2000)),
    protocol.Goal: st.builds(protocol.Goal, seq, vec, st.none() | vec, t, st.booleans()),
    protocol.Status: st.builds(protocol.Status, ids, seq, st.sampled_from(protocol.STATUS_EVENTS), vec, t,
                               st.text(max_size=50), st.floats(0, 1e5)),
    protocol.Task: st.builds(protocol.Task, seq, seq, ids, ids, vec, vec, st.text(max_size=40), t),
    protocol.Measurement: st.builds(protocol.Measurement, ids, seq, seq, ids, ids, vec, vec,
                                    st.floats(-1e6, 1e6), st.booleans(), t),
    protocol.Estimate: st.builds(protocol.Estimate, seq, t, st.integers(1, 5000), st.binary(max_size=400),
                                 st.none() | st.floats(0, 10)),
    protocol.Control: st.builds(protocol.Control, st.sampled_from(protocol.CONTROL_COMMANDS),
                                st.floats(0, 2e9), st.floats(0.01, 1000), t),
}


@pytest.mark.parametrize("cls", list(MESSAGES), ids=lambda c: c.__name__)
@settings(max_examples=150, deadline=None)
@given(data=st.data())
def test_round_trip(cls, data):
    msg = data.draw(MESSAGES[cls])
    assert protocol.decode(cls, protocol.encode(msg)) == msg


@pytest.mark.parametrize("cls", list(MESSAGES), ids=lambda c: c.__name__)
@settings(max_examples=200, deadline=None)
@given(junk=st.binary(max_size=300))
def test_random_bytes_are_rejected_cleanly(cls, junk):
    try:
        protocol.decode(cls, junk)
    except InputError:
        return
    pytest.fail("random bytes decoded as a message")


def _body(msg):
    return msgpack.unpackb(protocol.encode(msg), raw=False)


def _at(cls, field):
    """Where ``field`` sits in an encoded ``cls`` (after the version and the type)."""
    return 2 + [f.name for f in dataclasses.fields(cls)].index(field)


GOOD = protocol.Measurement("tdlas_ugv0", 3, 7, "ugv0", "uav0", (1.0, 2.0, 0.5), (3.0, 4.0, 9.5), 2.5, True, 10.0)


@pytest.mark.parametrize("field,value,words", [
    ("value", float("nan"), "finite"), ("value", float("inf"), "finite"),
    ("ugv_m", [1.0, 2.0], "[x, y, z]"), ("ugv_m", [1.0, "a", 0.0], "number"),
    ("uav_m", [1e9, 0.0, 0.0], "out of range"), ("seq", -1, "out of range"), ("seq", 1.5, "integer"),
    ("valid", 1, "true or false"), ("sensor", "a/b", "letters"), ("time_s", -5.0, "out of range"),
    ("task_id", True, "integer"),
])
def test_bad_fields_are_named(field, value, words):
    body = _body(GOOD)
    body[_at(protocol.Measurement, field)] = value
    with pytest.raises(InputError) as exc:
        protocol.decode(protocol.Measurement, msgpack.packb(body))
    assert field in str(exc.value) and words in str(exc.value)


def test_foreign_version_unknown_and_missing_fields_are_rejected():
    body = _body(GOOD)
    for change, words in ((lambda b: b.__setitem__(0, protocol.SCHEMA_VERSION + 1), "schema version"),
                          (lambda b: b.__setitem__(0, 3), "schema version 3, expected 4"),
                          (lambda b: b.append(1), "14 fields, expected at most 13"),
                          (lambda b: b.__delitem__(slice(_at(protocol.Measurement, "value"), None)),
                           "Measurement.value: missing"),
                          (lambda b: b.__setitem__(1, "Goal"), "expected Measurement")):
        b = list(body)
        change(b)
        with pytest.raises(InputError, match=words):
            protocol.decode(protocol.Measurement, msgpack.packb(b))
    for not_an_array in ({"v": protocol.SCHEMA_VERSION, "type": "Measurement"}, [protocol.SCHEMA_VERSION], 7):
        with pytest.raises(InputError, match="msgpack array"):
            protocol.decode(protocol.Measurement, msgpack.packb(not_an_array))
    with pytest.raises(InputError, match="at most"):
        protocol.decode(protocol.Estimate, b"\x00" * (protocol.MAX_PAYLOAD_BYTES + 1))


def test_keys_are_built_in_one_place():
    k = protocol.Keys("m1")
    assert k.state("uav", "uav3") == "swarm/m1/uav/uav3/state"
    assert k.goal("ugv", "ugv0") == "swarm/m1/ugv/ugv0/goal"
    assert k.status("uav") == "swarm/m1/uav/*/status"
    assert k.task("ugv0") == "swarm/m1/task/ugv0"
    assert k.measurement("tdlas_ugv0", 5) == "swarm/m1/measurement/tdlas_ugv0/5"
    assert k.estimate() == "swarm/m1/estimate" and k.control() == "swarm/m1/control"
    assert k.alive("sensor", "tdlas_ugv0") == "swarm/m1/alive/sensor/tdlas_ugv0"
    with pytest.raises(InputError):
        protocol.Keys("bad/name")
    assert math.isfinite(protocol.MAX_COORD_M)


def test_a_sweep_readings_path_is_checked_like_every_position():
    """``uav_path_m``: at most MAX_PATH finite [x, y, z]; anything else is rejected, naming it."""
    from swarm.sensors import MAX_PATH

    ok = protocol.Measurement(*[getattr(GOOD, f) for f in ("sensor", "seq", "task_id", "ugv_id", "uav_id",
                                                           "ugv_m", "uav_m", "value", "valid", "time_s")],
                              True, "", ((3.0, 4.0, 9.0), (3.0, 4.5, 9.0)))
    assert protocol.decode(protocol.Measurement, protocol.encode(ok)) == ok
    for bad, words in (([[1.0, 2.0]], r"uav_path_m\[0\]: expected \[x, y, z\]"),
                       ([[1.0, 2.0, float("nan")]], r"uav_path_m\[0\]\[2\]"),
                       ([[1.0, 2.0, 3.0]] * (MAX_PATH + 1), f"at most {MAX_PATH}"), (7, "uav_path_m")):
        b = _body(ok)
        b[_at(protocol.Measurement, "uav_path_m")] = bad
        with pytest.raises(InputError, match=words):
            protocol.decode(protocol.Measurement, msgpack.packb(b))
