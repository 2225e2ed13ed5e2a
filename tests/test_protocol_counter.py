"""The 4-bit rolling counter rule: +1 per frame of an identifier, 15 wraps to 0."""

from __future__ import annotations

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rig.protocol import COUNTER_MODULO, CounterCheck, CounterError, counter_jump


def test_modulo_is_sixteen() -> None:
    assert COUNTER_MODULO == 16


def test_wrap_around_15_to_0_is_in_sequence() -> None:
    check = CounterCheck("SYNC")
    for counter in [13, 14, 15]:
        assert check.check(counter) == 0
    assert check.expected == 0
    assert check.check(0) == 0
    assert check.check(1) == 0
    assert check.errors == 0
    assert counter_jump(0, 15) == 1  # 0 where 15 was due: one frame lost across the wrap


def test_long_sequence_over_many_wraps_has_no_error() -> None:
    check = CounterCheck("FEEDBACK")
    for cycle in range(100):
        check.check_or_raise(cycle % COUNTER_MODULO)
    assert check.errors == 0
    assert check.expected == 100 % COUNTER_MODULO


def test_first_frame_sets_the_sequence() -> None:
    check = CounterCheck("AUX")
    assert check.expected is None
    assert check.check(9) == 0
    assert check.expected == 10


def test_jump_is_reported_with_its_size() -> None:
    check = CounterCheck("COMMAND")
    check.check(14)
    assert check.check(2) == 3  # expected 15, got 2: 15 -> 0 -> 1 -> 2 lost three
    assert check.errors == 1
    # resynchronised on the frame received
    assert check.check(3) == 0
    assert check.errors == 1


def test_repeated_counter_is_a_jump_of_fifteen() -> None:
    check = CounterCheck("SYNC")
    check.check(5)
    assert check.check(5) == 15


def test_check_or_raise_gives_a_counter_error() -> None:
    check = CounterCheck("COMMAND")
    check.check_or_raise(15)
    check.check_or_raise(0)
    with pytest.raises(CounterError, match=r"^COMMAND: counter 4, expected 1 \(jump 3\)$") as e:
        check.check_or_raise(4)
    assert (e.value.message_name, e.value.got, e.value.expected, e.value.jump) == (
        "COMMAND", 4, 1, 3,
    )
    assert check.errors == 1
    check.check_or_raise(5)  # back in sequence after the jump


@settings(max_examples=200)
@given(st.integers(0, 15), st.integers(0, 15))
def test_counter_jump_is_forward_distance_mod_16(expected: int, lost: int) -> None:
    got = (expected + lost) % COUNTER_MODULO
    assert counter_jump(got, expected) == lost
    check = CounterCheck("X")
    check.check((expected - 1) % COUNTER_MODULO)
    assert check.check(got) == lost
    assert check.errors == (1 if lost else 0)
