"""FAST action tokens (Pertsch et al., 2025): a chunk's DCT coefficients, quantised, compressed by BPE.

Encoding a (T, A) chunk: the orthonormal DCT-II of each action dimension over the T steps
(`scipy.fft.dct(..., axis=0, norm="ortho")`), each coefficient times `scale` and rounded to an
integer, read row by row (all dims' lowest frequency first), shifted by `min_token` (the smallest
integer seen when fitting; smaller ones are clipped to it) and written as the characters with
those code points; a byte-level BPE fitted on the training chunks turns that string into token
ids (`vocab_size` of them). Decoding inverts each step; per element the error is at most
0.5 * sqrt(T) / scale inside the fitted range (each DCT basis column has unit norm). A sequence
that is not a whole chunk decodes by a defined fallback (see `decode`), never an exception.

On disk the folder is what transformers' `ProcessorMixin.save_pretrained` writes for the FAST
processor that LeRobot's `lerobot-train-tokenizer` and pi0_fast's `action_tokenizer_name` use:
`processor_config.json` (scale, vocab_size, min_token, time_horizon, action_dim) and the BPE
tokenizer's files in `bpe_tokenizer/` (transformers 5) or beside it (older folders). Such a folder
loads here without its remote code; a folder saved here names the processor class but carries no
code, so loading it through `AutoProcessor` needs that class's file.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np
from scipy.fft import dct, idct
from transformers import PreTrainedTokenizerFast

logger = logging.getLogger(__name__)

CONFIG_FILE = "processor_config.json"
TOKENIZER_FOLDER = "bpe_tokenizer"
PROCESSOR_CLASS = "UniversalActionProcessor"
UNDECODABLE = "fast_undecodable_chunk"  # the logged event of a token sequence that is not a whole chunk


def _chunks(actions: np.ndarray, what: str) -> np.ndarray:
    array = np.asarray(actions, dtype=np.float64)
    array = array[None] if array.ndim == 2 else array
    if array.ndim != 3 or not np.isfinite(array).all():
        raise ValueError(f"{what}: expected finite action chunks (N, T, A) or (T, A), found shape "
                         f"{np.shape(actions)}{'' if np.isfinite(array).all() else ' with NaN/inf'}")
    return array


def quantised(chunks: np.ndarray, scale: float) -> np.ndarray:
    """(N, T, A) -> (N, T * A) integer DCT coefficients, row by row (see the module)."""
    return np.around(dct(chunks, axis=1, norm="ortho") * scale).astype(np.int64).reshape(len(chunks), -1)


class FastTokenizer:
    """Chunks (N, T, A) <-> N token-id lists (see the module). `time_horizon` and `action_dim` are
    the chunk shape it was fitted on; decoding expects that shape."""

    def __init__(self, bpe: PreTrainedTokenizerFast, scale: float, vocab_size: int, min_token: int,
                 time_horizon: int, action_dim: int):
        self.bpe, self.scale, self.vocab_size, self.min_token = bpe, float(scale), int(vocab_size), int(min_token)
        self.time_horizon, self.action_dim = int(time_horizon), int(action_dim)

    @classmethod
    def fit(cls, chunks: np.ndarray, scale: float = 10.0, vocab_size: int = 1024) -> FastTokenizer:
        """A byte-level BPE of `vocab_size` tokens over the quantised coefficients of `chunks`."""
        from tokenizers import ByteLevelBPETokenizer
        from tokenizers.trainers import BpeTrainer

        chunks = _chunks(chunks, "FAST tokenizer fit")
        integers = quantised(chunks, scale)
        low, high = int(integers.min()), int(integers.max())
        if high - low >= vocab_size:
            raise ValueError(f"FAST tokenizer fit: expected vocab_size above the {high - low + 1} quantised values "
                             f"({low}..{high} at scale {scale}), found {vocab_size}; raise vocab_size or lower scale")
        bpe = ByteLevelBPETokenizer()
        trainer = BpeTrainer(vocab_size=vocab_size, min_frequency=2, special_tokens=[], show_progress=False,
                             initial_alphabet=[chr(i) for i in range(high - low + 1)], max_token_length=10000)
        bpe._tokenizer.train_from_iterator(("".join(map(chr, row - low)) for row in integers), trainer=trainer)
        wrapped = PreTrainedTokenizerFast(tokenizer_object=bpe, clean_up_tokenization_spaces=False)
        return cls(wrapped, scale, vocab_size, low, chunks.shape[1], chunks.shape[2])

    def encode(self, chunks: np.ndarray) -> list[list[int]]:
        chunks = _chunks(chunks, "FAST tokenizer encode")
        if chunks.shape[1:] != (self.time_horizon, self.action_dim):
            raise ValueError(f"FAST tokenizer encode: expected chunks of ({self.time_horizon}, {self.action_dim}) "
                             f"(time steps, action dims) as fitted, found {chunks.shape[1:]}")
        rows = np.maximum(quantised(chunks, self.scale) - self.min_token, 0)
        return [self.bpe("".join(map(chr, row)))["input_ids"] for row in rows]

    def decode(self, tokens: list[list[int]]) -> tuple[np.ndarray, np.ndarray]:
        """(N, T, A) chunks and an (N,) bool: whether each sequence decoded to a whole chunk. One
        that does not is the event `UNDECODABLE`, logged, and takes the fallback: its coefficients
        are cut or zero-filled to T * A. They run lowest frequency first, so a short sequence loses
        its highest frequencies (a smoother chunk) and an empty one is all zeros (the normalised
        mean action)."""
        chunks = np.zeros((len(tokens), self.time_horizon, self.action_dim))
        whole = np.zeros(len(tokens), dtype=bool)
        expected = self.time_horizon * self.action_dim
        for i, ids in enumerate(tokens):
            text = self.bpe.decode(list(ids))
            whole[i] = len(text) == expected
            if not whole[i]:
                logger.warning("%s: sequence %d of %d tokens decodes to %d coefficients, expected %d (%d x %d); "
                               "the fallback %s them", UNDECODABLE, i, len(ids), len(text), expected,
                               self.time_horizon, self.action_dim, "cuts" if len(text) > expected else "zero-fills")
            integers = np.zeros(expected)
            decoded = np.fromiter(map(ord, text[:expected]), dtype=np.int64) + self.min_token
            integers[: len(decoded)] = decoded
            chunks[i] = idct(integers.reshape(self.time_horizon, self.action_dim) / self.scale, axis=0, norm="ortho")
        return chunks, whole

    def save(self, folder: str | Path) -> Path:
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        config = {"action_dim": self.action_dim, "min_token": self.min_token, "processor_class": PROCESSOR_CLASS,
                  "scale": self.scale, "time_horizon": self.time_horizon, "vocab_size": self.vocab_size}
        (folder / CONFIG_FILE).write_text(json.dumps(config, indent=2) + "\n")
        self.bpe.save_pretrained(folder / TOKENIZER_FOLDER)
        return folder

    @classmethod
    def load(cls, folder: str | Path, time_horizon: int | None = None, action_dim: int | None = None) -> FastTokenizer:
        """A folder saved here or by LeRobot's tool; `time_horizon` / `action_dim` fill a config that
        leaves them null (the Hub's universal FAST tokenizer)."""
        folder = Path(folder)
        path = folder / CONFIG_FILE
        if not path.is_file():
            raise FileNotFoundError(f"FAST tokenizer {folder}: expected {CONFIG_FILE} (a folder written by "
                                    "vlact-fit-fast-tokenizer or lerobot-train-tokenizer), found none")
        config = json.loads(path.read_text())
        missing = [k for k in ("scale", "vocab_size", "min_token") if k not in config]
        shape = {"time_horizon": config.get("time_horizon") or time_horizon,
                 "action_dim": config.get("action_dim") or action_dim}
        missing += [k for k, v in shape.items() if v is None]
        if missing:
            raise ValueError(f"FAST tokenizer {path}: expected the fields {missing}, found keys {sorted(config)}")
        files = folder / TOKENIZER_FOLDER if (folder / TOKENIZER_FOLDER).is_dir() else folder
        bpe = PreTrainedTokenizerFast.from_pretrained(str(files))
        return cls(bpe, config["scale"], config["vocab_size"], config["min_token"], **shape)
