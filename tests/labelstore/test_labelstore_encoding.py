"""A trajectory's bytes and a label's digest: pinned values, round trips, what changes a digest."""

from __future__ import annotations

import numpy as np
import pytest

from spectator.labelstore import content_digest, decode_observations, encode_observations

X = np.arange(6, dtype=np.float32).reshape(3, 2) / 4


def test_the_bytes_and_the_digest_are_pinned() -> None:
    assert encode_observations(X).hex() == "000000000000803e0000003f0000403f0000803f0000a03f"
    assert content_digest("key-csc", "rater", 1.5, X) == (
        "5b237c51de936b2b7134f84c141bdd2ecaad2826b5517f312d866c1fc989b90c"
    )


def test_observations_round_trip_whatever_their_layout(rng: np.random.Generator) -> None:
    x = rng.normal(size=(17, 5)).astype(np.float32)
    blob = encode_observations(x)
    assert len(blob) == 4 * 17 * 5
    np.testing.assert_array_equal(decode_observations(blob, 17, 5), x)
    fortran, wide = np.asfortranarray(x), x.astype(np.float64)
    assert encode_observations(fortran) == encode_observations(wide) == blob
    assert content_digest("m-csc", "s", 2.0, fortran) == content_digest("m-csc", "s", 2.0, x)
    with pytest.raises(ValueError, match="cannot hold 17 × 4 float32"):
        decode_observations(blob, 17, 4)


def test_every_part_of_a_label_changes_its_digest() -> None:
    same = content_digest("key-csc", "rater", 1.5, X)
    others = [
        content_digest("key-emb", "rater", 1.5, X),
        content_digest("key-csc", "oracle", 1.5, X),
        content_digest("key-csc", "rater", 1.5 + 1e-12, X),
        content_digest("key-csc", "rater", 1.5, X + np.float32(1e-3)),
        content_digest("key-csc", "rater", 1.5, X.reshape(2, 3)),  # same bytes, other shape
        content_digest("key-cs", "crater", 1.5, X),  # the separators keep the fields apart
    ]
    assert same not in others and len(set(others)) == len(others)
