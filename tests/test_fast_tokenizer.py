"""The FAST tokenizer: DCT, quantisation and BPE, against the equations written out here; its folders.

The DCT is written by hand (the orthonormal DCT-II matrix), not taken from the code under test:
decode(encode(x)) must equal C^T round(scale * C x) / scale, and stay within the quantisation
bound 0.5 * sqrt(T) / scale of x on every element.
"""

from __future__ import annotations

import json
import logging
import math
from typing import ClassVar

import numpy as np
import pytest
from transformers.processing_utils import ProcessorMixin

from lerobot_vlact.policies.vlact.heads.fast_tokenizer import UNDECODABLE, FastTokenizer

T, A, SCALE = 10, 7, 10.0


def dct_matrix(n: int) -> np.ndarray:
    """C[k, j] = sqrt((1 if k == 0 else 2) / n) * cos(pi * (2j + 1) * k / (2n)): orthonormal DCT-II."""
    k, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.sqrt(np.where(k == 0, 1.0, 2.0) / n) * np.cos(math.pi * (2 * j + 1) * k / (2 * n))


def smooth_chunks(count: int, seed: int) -> np.ndarray:
    """LIBERO-like deltas in [-1, 1]: slow sinusoids per dim, the gripper (last dim) at -1 or +1."""
    rng = np.random.default_rng(seed)
    t = np.linspace(0, 1, T)[None, :, None]
    chunks = 0.6 * np.sin(2 * math.pi * (rng.uniform(0.1, 0.8, (count, 1, A)) * t + rng.uniform(0, 1, (count, 1, A))))
    chunks[..., -1] = np.where(rng.random((count, 1)) < 0.8, -1.0, 1.0)  # open 80% of the time
    return chunks


def step_chunks(count: int, seed: int) -> np.ndarray:
    """Chunks where the gripper closes at a random step and one joint jumps."""
    rng = np.random.default_rng(seed)
    chunks = smooth_chunks(count, seed)
    steps = np.arange(T)[None, :]
    chunks[..., -1] = np.where(steps >= rng.integers(1, T, (count, 1)), 1.0, -1.0)
    chunks[..., 0] += np.where(steps >= rng.integers(1, T, (count, 1)), 0.5, 0.0)
    return chunks


@pytest.fixture(scope="module")
def fitted() -> FastTokenizer:
    return FastTokenizer.fit(np.concatenate([smooth_chunks(300, 0), step_chunks(300, 1)]), scale=SCALE, vocab_size=512)


@pytest.mark.parametrize("make", [smooth_chunks, step_chunks], ids=["smooth", "steps"])
def test_the_round_trip_is_the_quantised_dct_and_within_its_bound(fitted, make):
    chunks = make(20, 7)
    tokens = fitted.encode(chunks)
    decoded, whole = fitted.decode(tokens)
    assert whole.all() and decoded.shape == (20, T, A)
    c = dct_matrix(T)
    expected = np.stack([c.T @ np.round(SCALE * (c @ x)) / SCALE for x in chunks])
    np.testing.assert_allclose(decoded, expected, atol=1e-9)
    assert np.abs(decoded - chunks).max() <= 0.5 * math.sqrt(T) / SCALE
    assert sum(map(len, tokens)) < chunks.size  # BPE compresses: fewer tokens than coefficients


def test_fit_save_load_gives_identical_tokens(fitted, tmp_path):
    chunks = step_chunks(10, 3)
    folder = fitted.save(tmp_path / "fast")
    config = json.loads((folder / "processor_config.json").read_text())
    assert config == {"action_dim": A, "min_token": fitted.min_token, "processor_class": "UniversalActionProcessor",
                      "scale": SCALE, "time_horizon": T, "vocab_size": 512}
    loaded = FastTokenizer.load(folder)
    assert loaded.encode(chunks) == fitted.encode(chunks)
    np.testing.assert_array_equal(loaded.decode(fitted.encode(chunks))[0], fitted.decode(fitted.encode(chunks))[0])


class UniversalActionProcessor(ProcessorMixin):
    """What LeRobot's `lerobot-train-tokenizer` saves: a ProcessorMixin with one tokenizer attribute
    and the FAST fields as init arguments (only its on-disk layout matters here)."""

    attributes: ClassVar[list[str]] = ["bpe_tokenizer"]
    bpe_tokenizer_class = "AutoTokenizer"

    def __init__(self, bpe_tokenizer, scale=10, vocab_size=1024, min_token=0, *, action_dim=None, time_horizon=None):
        self.scale, self.vocab_size, self.min_token = scale, vocab_size, min_token
        self.action_dim, self.time_horizon = action_dim, time_horizon
        super().__init__(bpe_tokenizer)


def test_a_folder_saved_by_transformers_processor_loads(fitted, tmp_path):
    saved = UniversalActionProcessor(fitted.bpe, scale=SCALE, vocab_size=512, min_token=fitted.min_token,
                                     action_dim=A, time_horizon=T)
    saved.save_pretrained(tmp_path / "lerobot_fast")
    chunks = smooth_chunks(5, 11)
    assert FastTokenizer.load(tmp_path / "lerobot_fast").encode(chunks) == fitted.encode(chunks)


def test_a_flat_folder_without_a_chunk_shape_loads_with_one_and_is_refused_without(fitted, tmp_path):
    folder = tmp_path / "hub_fast"  # the Hub's universal tokenizer: files beside the config, shape null
    fitted.bpe.save_pretrained(folder)
    (folder / "processor_config.json").write_text(json.dumps(
        {"scale": SCALE, "vocab_size": 512, "min_token": fitted.min_token, "time_horizon": None, "action_dim": None}))
    with pytest.raises(ValueError, match=r"expected the fields \['time_horizon', 'action_dim'\]"):
        FastTokenizer.load(folder)
    chunks = smooth_chunks(5, 12)
    assert FastTokenizer.load(folder, time_horizon=T, action_dim=A).encode(chunks) == fitted.encode(chunks)
    with pytest.raises(FileNotFoundError, match=r"expected processor_config.json"):
        FastTokenizer.load(tmp_path)


def test_a_sequence_that_is_not_a_whole_chunk_is_logged_and_takes_the_fallback(fitted, caplog):
    chunks = smooth_chunks(2, 5)
    tokens = fitted.encode(chunks)
    short = tokens[1][: len(tokens[1]) // 2]
    with caplog.at_level(logging.WARNING):
        decoded, whole = fitted.decode([tokens[0], short, [], tokens[0] + tokens[0]])
    assert whole.tolist() == [True, False, False, False]
    assert f"{UNDECODABLE}: sequence 1 of {len(short)} tokens decodes to" in caplog.text
    # the fallback by hand: the coefficients the short sequence holds, the rest zero, inverted
    kept = [ord(c) + fitted.min_token for c in fitted.bpe.decode(short)]
    coefficients = np.zeros(T * A)
    coefficients[: len(kept)] = kept
    by_hand = dct_matrix(T).T @ (coefficients.reshape(T, A) / SCALE)  # orthonormal: the inverse is the transpose
    np.testing.assert_allclose(decoded[1], by_hand, atol=1e-12)
    assert (decoded[2] == 0).all()  # nothing decoded: the normalised mean action
    np.testing.assert_allclose(decoded[3], decoded[0], atol=1e-12)  # too long: cut to the first chunk


def test_bad_input_is_refused_naming_what_was_expected(fitted):
    with pytest.raises(ValueError, match=r"expected vocab_size above the \d+ quantised values"):
        FastTokenizer.fit(smooth_chunks(50, 0) * 100, scale=SCALE, vocab_size=64)
    with pytest.raises(ValueError, match=r"expected chunks of \(10, 7\) .* found \(10, 6\)"):
        fitted.encode(smooth_chunks(2, 0)[..., :6])
    chunk = smooth_chunks(1, 0)
    chunk[0, 3, 2] = np.nan
    with pytest.raises(ValueError, match=r"expected finite action chunks .* with NaN/inf"):
        fitted.encode(chunk)
