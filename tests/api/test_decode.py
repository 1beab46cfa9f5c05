"""The JSON decoder of score requests and stream chunks: fast path bit-identical to orjson, fallback for the rest."""

from __future__ import annotations

import numpy as np
import orjson
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from api.decode import load_json

FIELDS = {"windows": 3, "window": 2}


def _as_orjson(body: bytes) -> dict:
    doc = orjson.loads(body)
    for name in FIELDS:
        if name in doc:
            doc[name] = np.asarray(doc[name], dtype=np.float64)
    return doc


@settings(max_examples=60, deadline=None)
@given(
    shape=st.tuples(st.integers(1, 3), st.integers(1, 4), st.integers(1, 6)),
    data=st.data(),
    ints=st.booleans(),
)
def test_rectangular_numbers_decode_to_the_same_float64_as_orjson(shape, data, ints):
    n = int(np.prod(shape))
    numbers = st.integers(-(2**62), 2**62) if ints else st.floats(allow_nan=False, allow_infinity=False)
    values = np.array(data.draw(st.lists(numbers, min_size=n, max_size=n)), dtype=object).reshape(shape).tolist()
    body = orjson.dumps({"windows": values, "sfreq": 200, "ch_names": ["Cz"] * shape[1], "units": "uV"})
    fast = load_json(body, FIELDS)
    assert isinstance(fast["windows"], np.ndarray) and fast["windows"].dtype == np.float64
    expected = _as_orjson(body)
    np.testing.assert_array_equal(fast["windows"], expected["windows"])
    assert {k: v for k, v in fast.items() if k != "windows"} == {k: v for k, v in expected.items() if k != "windows"}


def test_a_window_and_a_text_chunk_take_the_fast_path():
    window = load_json(b'{"window": [[1, 2.5], [3, -4e-3]], "sfreq": 200.0, "ch_names": ["Cz", "Pz"]}', FIELDS)
    np.testing.assert_array_equal(window["window"], [[1, 2.5], [3, -4e-3]])
    assert window["ch_names"] == ["Cz", "Pz"] and window["sfreq"] == 200.0
    chunk = load_json('{"chunk": [[1.5, 2], [3, 4]]}', {"chunk": 2})
    np.testing.assert_array_equal(chunk["chunk"], [[1.5, 2], [3, 4]])
    # the unused field as null, as ScoreRequest writes it, keeps the fast path (an array, not orjson's lists)
    dumped = load_json(b'{"windows": null, "window": [[1, 2.5]], "sfreq": 200.0}', FIELDS)
    assert isinstance(dumped["window"], np.ndarray) and dumped["windows"] is None


@pytest.mark.parametrize("body", [
    b'{"window": [[1, 2], [3]]}',  # ragged
    b'{"window": [[[1], 2], [3, 4]]}',  # a nested array of one number keeps the row length
    b'{"window": [[[], [1, 2], 3], [4, 5, 6]]}',  # nested arrays whose sizes add up to the row length
    b'{"window": [[1, 2], [3, 4]], "ch_names": ["a[0]", "b"]}',  # a bracket inside a string
    b'{"window": [[null, 2], [3, 4]]}',
    b'{"window": [[true, 2], [3, 4]]}',
    b'{"window": [["1", 2], [3, 4]]}',
    b'{"window": [[{"a": 1}, 2], [3, 4]]}',
    b'{"window": []}',
    b'{"window": [[]]}',
    b'{"window": 5}',
    b'{"window": [[1, 2]], "window": [[3, 4]]}',  # duplicate keys: orjson keeps the last
    b'{"window": [[1, 2]], "windows": [[[3, 4]]]}',  # both fields: the route names the problem
    b'{"windows": [[1, 2], [3, 4]]}',  # too few dimensions
    b'[[1, 2], [3, 4]]',
])
def test_anything_else_is_exactly_what_orjson_parses(body):
    assert load_json(body, FIELDS) == orjson.loads(body)


@pytest.mark.parametrize("body", [b"", b"{", b'\xef\xbb\xbf{"window": [[1, 2]]}', '\ufeff{"window": [[1, 2]]}', b'{"window": [[1e400]]}', b'{"window": [[1, 2]]} trailing',
                                  b'{"window": ' + b"[" * 2000 + b"]" * 2000 + b"}"])
def test_invalid_json_raises_orjsons_error(body):
    with pytest.raises(orjson.JSONDecodeError):
        load_json(body, FIELDS)
