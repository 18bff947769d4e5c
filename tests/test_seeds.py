"""The held-out protocol's seed sets and the ``--seeds`` syntax."""

from __future__ import annotations

import pytest

from minefish.core.errors import InvalidInputError
from minefish.core.seeds import DEVELOPMENT, HELD_OUT, parse_seeds, seed_set


def test_the_two_sets_do_not_overlap() -> None:
    assert not set(DEVELOPMENT) & set(HELD_OUT)
    assert len(HELD_OUT) >= 40  # enough for a campaign's 40 held-out seeds


def test_named_sets_and_counts() -> None:
    assert parse_seeds("held-out:3") == [100000, 100001, 100002]
    assert parse_seeds("dev:2") == [0, 1]
    assert len(parse_seeds("held-out")) == len(HELD_OUT)
    assert seed_set(parse_seeds("held-out:40")) == "held_out"
    assert seed_set(parse_seeds("dev:5")) == "development"
    assert seed_set([1, 100000]) == "mixed"
    assert seed_set([50000]) == "other"


def test_explicit_seeds() -> None:
    assert parse_seeds("100-102,7") == [7, 100, 101, 102]
    assert parse_seeds("3,3") == [3]


@pytest.mark.parametrize("bad", ["held-out:0", "held-out:x", "dev:5001", "9-3", "a", "", "-1"])
def test_bad_seeds_name_the_option(bad: str) -> None:
    with pytest.raises(InvalidInputError) as err:
        parse_seeds(bad)
    assert "--seeds" in str(err.value)
