"""NMEA framing: a byte stream from the receiver cut into sentence texts.

A sentence runs from a '$' to a line ending, the next '$', or a byte that is not text.
Bytes outside any sentence are garbage (blanks aside); a sentence cut by a binary byte
that looked like one is ``truncated``, one longer than ``max_line_chars`` is ``overlong``.
Pure: bytes in, texts out.
"""

from __future__ import annotations

import re
from collections.abc import Callable

_NOT_TEXT = re.compile(rb"[^\x20-\x23\x25-\x7e]")
"""Ends a sentence's text: a line ending, the next '$', or a binary byte."""
_LOOKS_LIKE_ADDRESS = re.compile(r"^\$[A-Z][A-Z0-9]{4},")
_BLANKS = b" \t\r\n"
_CR, _LF, _DOLLAR = 0x0D, 0x0A, 0x24


class SentenceFramer:
    """Cuts bytes into sentences across reads; ``on_bad(kind, text)`` for a truncated or an
    overlong one, ``on_garbage(count)`` for bytes outside any sentence."""

    def __init__(self, max_line_chars: int, on_bad: Callable[[str, str], None],
                 on_garbage: Callable[[int], None]) -> None:
        self.max_line_chars = max_line_chars
        self.on_bad = on_bad
        self.on_garbage = on_garbage
        self._line = bytearray()
        self._in_sentence = False
        self._skipping = False

    @property
    def buffered_bytes(self) -> int:
        """Bytes held for a sentence not yet ended; never more than ``max_line_chars``."""
        return len(self._line)

    def cut(self) -> None:
        """The stream was cut: the sentence in progress is dropped as ``truncated``."""
        if self._in_sentence and not self._skipping:
            self.on_bad("truncated", self._line.decode("ascii"))
        self._line.clear()
        self._in_sentence = False
        self._skipping = False

    def feed(self, data: bytes, on_line: Callable[[str, bool], None]) -> None:
        """Split bytes into sentences: ``on_line(text, ended by a line ending rather than a '$')``."""
        pos, end = 0, len(data)
        while pos < end:
            if not self._in_sentence:
                start = data.find(b"$", pos)
                stop = end if start < 0 else start
                self.on_garbage(len(data[pos:stop].translate(None, _BLANKS)))
                if start < 0:
                    break
                self._begin_sentence()
                pos = start + 1
                continue
            special = _NOT_TEXT.search(data, pos)
            run_end = end if special is None else special.start()
            self._take(data[pos:run_end])
            pos = run_end
            if pos == end:
                break
            byte = data[pos]
            pos += 1
            if byte in (_CR, _LF):
                self._end_line(on_line, by_newline=True)
                self._in_sentence = False
            elif byte == _DOLLAR:
                self._end_line(on_line, by_newline=False)
                self._begin_sentence()
            else:
                self._abort_on_binary()

    def _begin_sentence(self) -> None:
        self._line = bytearray(b"$")
        self._in_sentence = True
        self._skipping = False

    def _take(self, run: bytes) -> None:
        if self._skipping:
            return
        if len(self._line) + len(run) > self.max_line_chars:
            self.on_bad("overlong", (self._line + run).decode("ascii"))
            self._skipping = True
            self._line.clear()
            return
        self._line += run

    def _end_line(self, on_line: Callable[[str, bool], None], by_newline: bool) -> None:
        text = None if self._skipping else self._line.decode("ascii").rstrip()
        self._skipping = False
        self._line.clear()
        if text is not None:
            on_line(text, by_newline)

    def _abort_on_binary(self) -> None:
        """A non-text byte inside a sentence: the 'sentence' was binary data, or got cut by it."""
        text = self._line.decode("ascii")
        if not self._skipping and _LOOKS_LIKE_ADDRESS.match(text):
            self.on_bad("truncated", text)
            self.on_garbage(1)
        else:
            self.on_garbage(1 + (0 if self._skipping else len(text)))
        self._line.clear()
        self._in_sentence = False
        self._skipping = False
