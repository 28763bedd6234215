"""Byte offsets of the samples of a JSON list or a JSONL file, read in chunks (memory: 16 bytes a sample).

`list_offsets` parses each element once to find where it ends (the JSON is decoded as latin-1, so
one character is one byte and every offset is a byte offset; JSON's syntax is ASCII), keeps only
its offsets, and raises at start-up on a file that is not a JSON list, naming the file and byte.
`jsonl_offsets` only looks for newlines; a broken line raises when its sample is drawn.
"""

from __future__ import annotations

import json
from array import array
from pathlib import Path

import numpy as np

CHUNK = 16 * 2**20
MAX_SAMPLE_BYTES = 4 * CHUNK  # a longer element is reported as broken rather than read on to the end
_WHITESPACE = " \t\n\r"


def jsonl_offsets(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the non-blank lines of `path`."""
    data = np.memmap(path, dtype=np.uint8, mode="r") if path.stat().st_size else np.zeros(0, np.uint8)
    newlines = [np.flatnonzero(data[at : at + CHUNK] == 10) + at for at in range(0, len(data), CHUNK)]
    ends = np.concatenate([*newlines, np.array([len(data)], dtype=np.int64)]).astype(np.int64)
    starts = np.concatenate([[0], ends[:-1] + 1]).astype(np.int64)
    keep = ends - starts > 0
    with open(path, "rb") as file:  # short lines may be only whitespace: look at those few
        for line in np.flatnonzero(keep & (ends - starts < 8)):
            file.seek(int(starts[line]))
            keep[line] = bool(file.read(int(ends[line] - starts[line])).strip())
    return starts[keep], ends[keep]


class _Reader:
    """A growing latin-1 window onto a file: `text[pos]` is the file's byte `base + pos`."""

    def __init__(self, file):
        self.file, self.text, self.base, self.eof = file, "", 0, False

    def more(self, pos: int) -> int:
        """Drops text before `pos`, appends the next chunk; the new position of `pos`."""
        chunk = self.file.read(CHUNK)
        self.eof = len(chunk) < CHUNK
        self.text = self.text[pos:] + chunk.decode("latin-1")
        self.base += pos
        return 0

    def skip_space(self, pos: int) -> int:
        while True:
            while pos < len(self.text) and self.text[pos] in _WHITESPACE:
                pos += 1
            if pos < len(self.text) or self.eof:
                return pos
            pos = self.more(pos)


def list_offsets(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the elements of the JSON list in `path`; each element must be an object."""
    decoder = json.JSONDecoder()
    starts, ends = array("q"), array("q")
    with open(path, "rb") as file:
        reader = _Reader(file)
        pos = reader.skip_space(reader.more(0))

        def fail(at: int, expected: str):
            found = reader.text[at : at + 20] if at < len(reader.text) else "the end of the file"
            raise ValueError(
                f"{path}: expected a JSON list of LLaVA-style samples; at byte {reader.base + at} "
                f"(sample {len(starts)}) expected {expected}, found {found!r}"
            )

        if pos >= len(reader.text) or reader.text[pos] != "[":
            fail(pos, "'['")
        pos = reader.skip_space(pos + 1)
        if pos < len(reader.text) and reader.text[pos] == "]":
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        while True:
            try:
                value, end = decoder.raw_decode(reader.text, pos)
                if end == len(reader.text) and not reader.eof:
                    raise json.JSONDecodeError("element may go on", reader.text, end)
            except json.JSONDecodeError as error:
                if reader.eof or len(reader.text) - pos > MAX_SAMPLE_BYTES:
                    fail(error.pos, f"a JSON value ({error.msg})")
                pos = reader.more(pos)
                continue
            if not isinstance(value, dict):
                fail(pos, "a JSON object")
            starts.append(reader.base + pos)
            ends.append(reader.base + end)
            pos = reader.skip_space(end)
            if pos < len(reader.text) and reader.text[pos] == "]":
                break
            if pos >= len(reader.text) or reader.text[pos] != ",":
                fail(pos, "',' or ']'")
            pos = reader.skip_space(pos + 1)
        tail = reader.skip_space(pos + 1)
        if tail < len(reader.text):
            fail(tail, "nothing after the list")
    return np.frombuffer(starts, dtype=np.int64).copy(), np.frombuffer(ends, dtype=np.int64).copy()
