"""``RedisWire`` writes commands with hiredis's ``pack_command``: the same RESP bytes as the
writer in Python it replaced, for every kind of argument the session store sends."""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from spectator.service.redis_wire import _encode, _encode_in_python

ARGUMENTS = st.one_of(
    st.text(),
    st.binary(),
    st.integers(-(2**80), 2**80),
    st.booleans(),
)


@given(st.lists(ARGUMENTS, min_size=1, max_size=40))
def test_a_command_is_the_same_bytes_either_way(args: list[object]) -> None:
    command = ("EVALSHA", *args)
    assert _encode(command) == _encode_in_python(command)


def test_a_vector_steps_command_is_the_same_bytes() -> None:
    keys = [f"spectator:s:{k:022d}" for k in range(128)]
    args = [5, 6, b"\x00\xff" * 60, 1_700_000_000_000, "session", b""] * 64
    command = ("EVALSHA", "a" * 40, len(keys), *keys, *args)
    assert _encode(command) == _encode_in_python(command)


def test_what_resp_cannot_carry_is_refused() -> None:
    with pytest.raises(TypeError, match="cannot send NoneType"):
        _encode(("SET", "key", None))
