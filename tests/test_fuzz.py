"""Hostile input: every decoder fuzzed with 10 000 cases per message type, and configs fuzzed.

Random bytes, wrong types, NaN and infinities, huge numbers, strings and arrays, wrong
versions, missing values and values too many: a decode either yields a valid message or is
rejected and counted; nothing else ever escapes, and memory stays bounded."""

import math
import random
import tracemalloc

import msgpack
import pytest
from hypothesis import given, settings, strategies as st

from agents.base import Agent
from swarm import protocol
from swarm.errors import InputError
from test_protocol import MESSAGES
from tests.conftest import THESIS

CASES = 10_000
PER_EXAMPLE = 10
"""Each hypothesis example decodes a valid message mutated 10 times by a mutator that
hypothesis seeds: 1000 examples make 10 000 cases per type at a tenth of the cost of
drawing every case through hypothesis (which the structured test below also does)."""
HUGE = (["x"] * 200_000, list(range(100_000)), "s" * 300_000, b"b" * 1_000_000,
        {str(i): i for i in range(20_000)}, [[[[[[[]]]]]]] * 1000, 2**64 - 1, -2**63)
SPECIAL = (None, True, False, math.nan, math.inf, -math.inf, 1e308, -0.0, 2**53 + 1, "", b"", [], {})


def _pack(obj) -> bytes:
    return msgpack.packb(obj, use_bin_type=True)


def _value(rng: random.Random, depth: int = 0):
    k = rng.randrange(10 if depth < 3 else 7)
    if k == 0:
        return rng.choice(SPECIAL)
    if k == 1:
        return rng.randint(-2**63, 2**64 - 1)
    if k == 2:
        return rng.uniform(-1e300, 1e300)
    if k == 3:
        return "".join(chr(rng.randrange(32, 0x2FF)) for _ in range(rng.randrange(200)))
    if k == 4:
        return rng.randbytes(rng.randrange(200))
    if k == 5:
        return rng.choice(HUGE) if rng.random() < 0.1 else rng.choice(SPECIAL)
    if k == 6:
        return [rng.uniform(-1e6, 1e6) for _ in range(rng.choice((0, 2, 3, 4, 7)))]
    if k == 7:
        return [_value(rng, depth + 1) for _ in range(rng.randrange(5))]
    if k == 8:
        return {str(_value(rng, 3)): _value(rng, depth + 1) for _ in range(rng.randrange(4))}
    return _value(rng, depth + 1)


def mutate(rng: random.Random, body: list) -> bytes:
    """A hostile payload from a valid message body ``[version, type, *values]``."""
    body = list(body)
    places = range(len(body))
    kind = rng.randrange(8)
    if kind == 0:
        return rng.randbytes(rng.randrange(600))
    if kind == 1:  # a wrong, non-finite or huge value (or type)
        body[rng.choice(places)] = _value(rng)
    elif kind == 2:  # a wrong or missing version
        body[0] = rng.choice((0, 2, 3, -1, 1.0, "1", None, 2**40, True))
    elif kind == 3:  # a value missing: the fields after it shift
        body.pop(rng.choice(places))
    elif kind == 4:  # one value too many, or a map as sent by version 3
        body = body + [_value(rng)] if rng.random() < 0.5 else {"v": body[0], "type": body[1], "x": _value(rng)}
    elif kind == 5:
        return _pack(_value(rng))
    elif kind == 6:  # valid msgpack, cut short or with a flipped byte
        raw = bytearray(_pack(body))
        if rng.random() < 0.5:
            return bytes(raw[:rng.randrange(len(raw))])
        raw[rng.randrange(len(raw))] ^= 1 << rng.randrange(8)
        return bytes(raw)
    else:
        for i in rng.sample(places, rng.randrange(1, len(body))):
            body[i] = _value(rng)
    return _pack(body)


_COUNT: dict = {}
# the fuzz test of a type and the check of its count read one _COUNT: one worker runs both
_COUNTED = [pytest.param(c, id=c.__name__, marks=pytest.mark.xdist_group(f"fuzz-{c.__name__}")) for c in MESSAGES]


def _check(cls, payload) -> None:
    agent = _AGENT
    before = agent.rejected
    msg = agent.decode(cls, "swarm/fuzz/uav/x/state", payload)  # raises nothing, ever
    _COUNT[cls] = _COUNT.get(cls, 0) + 1
    if msg is None:
        assert agent.rejected == before + 1
    else:  # what got through is a valid message that encodes back to itself
        assert isinstance(msg, cls) and protocol.decode(cls, protocol.encode(msg)) == msg


@pytest.mark.parametrize("cls", _COUNTED)
@settings(max_examples=CASES // PER_EXAMPLE, deadline=None, database=None)
@given(data=st.data(), seed=st.integers(0, 2**32))
def test_decoders_survive_ten_thousand_hostile_payloads_each_and_count_rejections(cls, data, seed):
    body = msgpack.unpackb(protocol.encode(data.draw(MESSAGES[cls])), raw=False)
    rng = random.Random(seed)
    for _ in range(PER_EXAMPLE):
        _check(cls, mutate(rng, body))


@pytest.mark.parametrize("cls", _COUNTED)
def test_each_decoder_saw_its_ten_thousand_cases(cls):
    if cls not in _COUNT:
        pytest.skip("the fuzz test of this type did not run in this session")
    assert _COUNT[cls] >= CASES


scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-2**63, 2**64 - 1), st.floats(),
    st.sampled_from([math.nan, math.inf, -math.inf, 1e308, -0.0, 2**53 + 1]),
    st.text(max_size=40), st.binary(max_size=40))
values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=6) |
                      st.dictionaries(st.text(max_size=8), inner, max_size=4), max_leaves=20)


@st.composite
def hostile(draw, cls):
    """The same kinds of damage, every choice drawn (and shrunk) by hypothesis."""
    body = msgpack.unpackb(protocol.encode(draw(MESSAGES[cls])), raw=False)
    kind = draw(st.integers(0, 5))
    if kind == 0:
        return draw(st.binary(max_size=600))
    if kind == 1:
        body[draw(st.integers(0, len(body) - 1))] = draw(values)
    elif kind == 2:
        body[0] = draw(values.filter(lambda v: v != protocol.SCHEMA_VERSION))
    elif kind == 3:
        body.pop(draw(st.integers(0, len(body) - 1)))
    elif kind == 4:
        body.append(draw(values))
    else:
        return _pack(draw(values))
    return _pack(body)


@pytest.mark.parametrize("cls", list(MESSAGES), ids=lambda c: c.__name__)
@settings(max_examples=500, deadline=None, database=None)
@given(data=st.data())
def test_decoders_survive_structured_hostile_payloads(cls, data):
    _check(cls, data.draw(hostile(cls)))


_AGENT = Agent("sensor", "fuzzer", bus=None, keys=protocol.Keys("fuzz"))


def test_huge_payloads_are_refused_with_bounded_memory():
    tracemalloc.start()
    try:
        for payload in (b"\xdd\xff\xff\xff\xff" + b"\x00" * 64,  # an array claiming 4 G elements
                        _pack(["x"] * 1_500_000),  # 3 MB of one-byte elements
                        b"\x00" * (protocol.MAX_PAYLOAD_BYTES + 1)):
            with pytest.raises(InputError):
                protocol.decode(protocol.Measurement, payload)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert peak < 200 * 2**20, f"decoding peaked at {peak / 2**20:.0f} MiB"


# -- configs ---------------------------------------------------------------------------
def _leaf_keys(model, prefix=""):
    from pydantic import BaseModel

    out = []
    for name, field in model.model_fields.items():
        ann = field.annotation
        if isinstance(ann, type) and issubclass(ann, BaseModel):
            out += _leaf_keys(ann, f"{prefix}{name}.")
        else:
            out.append(prefix + name)
    return out


def _config_keys():
    from swarm.config import MissionConfig

    return _leaf_keys(MissionConfig) + ["nope", "swarm.nope", "world.size_m.x", ""]


yaml_values = st.one_of(
    st.sampled_from(["-1", "0", "1e309", ".nan", ".inf", "-.inf", "null", "true", "[]", "{}", "[1, 2]",
                     "[[1, 2], [3]]", "'x'", "M9-9", "pyramid_99_9_9", "cube_9_8_8", "free", "1e12",
                     "[1.5, 1.5]", "9999999999999999999999", "{a: 1}", "'", "[", "&a *a", "!!python/object:os.system x"]),
    st.integers(-10, 10_000).map(str), st.floats(-1e3, 1e3).map(repr), st.text(max_size=12))


@settings(max_examples=150, deadline=None, database=None)
@given(overrides=st.lists(st.tuples(st.sampled_from(_config_keys()), yaml_values), min_size=1, max_size=4))
def test_random_config_overrides_end_in_a_valid_setup_or_a_clean_error(overrides):
    from swarm.build import build
    from swarm.config import load_mission_config

    try:
        cfg = load_mission_config(None, [*THESIS, *(f"{k}={v}" for k, v in overrides)])
        if cfg.beams <= 10_000 and cfg.swarm.ugvs * cfg.swarm.uavs <= 64:
            build(cfg)
    except InputError as exc:
        assert "\n" not in str(exc).strip() and str(exc)


@settings(max_examples=200, deadline=None, database=None)
@given(text=st.text(max_size=300) | st.binary(max_size=300).map(lambda b: b.decode("latin-1")))
def test_random_config_files_end_in_a_clean_error(tmp_path_factory, text):
    from swarm.config import load_mission_config

    path = tmp_path_factory.mktemp("cfg") / "c.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogateescape")
    try:
        load_mission_config(path)
    except InputError as exc:
        assert str(exc)
