"""Bad NMEA input, generated: the reader never crashes or hangs, holds bounded memory, counts every
bad sentence by its kind and drops it, and reads the valid sentences around the garbage exactly as
it reads them without it. See docs/reliability.md, "Bad input"; the hand-written cases of each
kind are in tests/test_nmea.py.
"""

from __future__ import annotations

import math
import random
import string
from collections import Counter
from datetime import UTC, datetime, timedelta

import pynmea2
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gpsguard.nmea import (
    BAD_KINDS,
    KNOT_MPS,
    MAX_PARTS_PER_EPOCH,
    MAX_SENTENCE_NAMES,
    MAX_SPEED_MPS,
    OTHER_SENTENCES,
    GpsEpoch,
    NmeaReader,
)
from gpsguard_tools.nmea_writer import format_gga, format_rmc, format_vtg, with_checksum

FUZZ = settings(max_examples=1000, deadline=None, derandomize=True, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
"""Deterministic (derandomised, no example database): a CI run tries the same inputs each time."""
START = datetime(2024, 5, 1, 12, 0, 0, tzinfo=UTC)
LAT, LON = 48.1173, 11.516667
MAX_LINE = NmeaReader().config.max_line_chars
KNOWN_TYPES = frozenset(pynmea2.TalkerSentence.sentence_types)


def epoch_lines(i: int, ending: str, talker: str = "GP") -> list[str]:
    t = START + timedelta(seconds=i / 10)
    lat = LAT + i * 1e-5
    lines = [format_rmc(t, lat, LON, 10.0, 45.0, talker=talker), format_vtg(10.0, 45.0, talker=talker),
             format_gga(t, lat, LON, talker=talker),
             with_checksum(f"{talker}GSV,1,1,02,01,40,083,46,02,17,308,41")]
    return [line.replace("\r\n", ending) for line in lines]


def read(data: bytes, chunks: list[int] | None = None) -> tuple[list[GpsEpoch], NmeaReader]:
    reader = NmeaReader()
    epochs: list[GpsEpoch] = []
    pos = 0
    for size in chunks or [len(data)]:
        epochs += reader.feed(data[pos:pos + size], 0.0)
        pos += size
        assert reader.buffered_bytes <= MAX_LINE
    epochs += reader.feed(data[pos:], 0.0)
    assert reader.buffered_bytes <= MAX_LINE
    return epochs + reader.flush(math.inf), reader


# --- generators of bad sentences, each of a known kind --------------------------------------------

def _fields(line: str) -> list[str]:
    return line[1:line.index("*")].split(",")


def _join(fields: list[str], ending: str = "\r\n") -> str:
    return with_checksum(",".join(fields)).replace("\r\n", ending)


sample_line = st.builds(lambda i, kind: epoch_lines(i, "\r\n")[kind], st.integers(0, 50), st.integers(0, 3))
endings = st.sampled_from(["\r\n", "\n", "\r"])


@st.composite
def checksum_errors(draw: st.DrawFn) -> tuple[str, str]:
    line = draw(sample_line).rstrip()
    good = line[-2:]
    bad = draw(st.integers(0, 255).filter(lambda v: v != int(good, 16)))
    return "checksum_error", f"{line[:-2]}{bad:02X}" + draw(endings)


@st.composite
def without_checksum(draw: st.DrawFn) -> tuple[str, str]:
    return "no_checksum", draw(sample_line).split("*")[0] + draw(endings)


@st.composite
def truncated(draw: st.DrawFn) -> tuple[str, str]:
    """Cut short and then ended by the next sentence's '$' (placed last) or by a binary byte."""
    line = draw(sample_line).rstrip()
    cut = draw(st.integers(7, len(line) - 3))  # keeps "$GPxxx," and never the whole "*hh"
    tail = draw(st.sampled_from(["", "\x00", "\x1b", "\t", "\x7f", "\x9a", "\xb5"]))
    return "truncated", line[:cut] + tail


@st.composite
def parse_errors(draw: st.DrawFn) -> tuple[str, str]:
    fields = _fields(draw(sample_line.filter(lambda x: "GSV" not in x)))
    how = draw(st.sampled_from(["fewer", "more", "letter"]))
    if how == "fewer":
        fields = fields[:draw(st.integers(1, 7))]
    elif how == "more":
        fields = fields + ["1"] * draw(st.integers(6, 12))
    else:  # a letter where a number goes: time, latitude, or the speed/course/satellites field
        index = 1 if fields[0].endswith("VTG") else draw(st.sampled_from([1, 2, 7]))
        if fields[0].endswith("VTG"):
            index = draw(st.sampled_from([1, 5, 7]))
        fields[index] = draw(st.sampled_from(["1O.5", "x", "12a001", "--1", "1.2.3", "0x10"]))
    return "parse_error", _join(fields, draw(endings))


@st.composite
def unknown_types(draw: st.DrawFn) -> tuple[str, str]:
    # "GPxxQ" would be a query ("GP" asks "xx" for a sentence), a valid sentence
    kind = draw(st.text(string.ascii_uppercase, min_size=3, max_size=3).filter(
        lambda t: t not in KNOWN_TYPES and not t.endswith("Q")))
    body = draw(st.lists(st.text(string.digits + ".", max_size=6), min_size=1, max_size=8))
    return "unknown_type", _join([f"GP{kind}", *body], draw(endings))


def _absurd_number(lo: float, hi: float) -> st.SearchStrategy[str]:
    return st.floats(lo, hi).map(lambda v: f"{v:.3f}") | st.sampled_from(["nan", "NaN", "inf", "-inf"])


@st.composite
def out_of_range(draw: st.DrawFn) -> tuple[str, str]:
    line = draw(sample_line.filter(lambda x: "RMC" in x or "GGA" in x))
    fields = _fields(line)
    rmc = "RMC" in fields[0]
    choices = {  # field index → absurd text
        "latitude": (3 if rmc else 2, st.integers(91, 99).map(lambda d: f"{d}07.038")),
        "longitude": (5 if rmc else 4, st.integers(181, 999).map(lambda d: f"{d:03d}31.000")),
        "minutes": (3 if rmc else 2, st.integers(60, 99).map(lambda m: f"48{m}.000")),
        "time": (1, st.integers(24, 99).map(lambda h: f"{h:02d}0000.00")),
    }
    if rmc:
        choices["speed"] = (7, _absurd_number(MAX_SPEED_MPS / KNOT_MPS + 1, 1e7))
        choices["course"] = (8, _absurd_number(360.5, 1e6))
        choices["date"] = (9, st.sampled_from(["320524", "011324", "000524", "300224"]))
        choices["no position"] = (3, st.just(""))
    else:
        choices["hdop"] = (8, _absurd_number(100.5, 1e9))
        choices["altitude"] = (9, _absurd_number(100_001.0, 1e9))
        choices["quality"] = (6, st.sampled_from(["9", "10", "99"]))
        choices["no position"] = (2, st.just(""))
    index, values = choices[draw(st.sampled_from(sorted(choices)))]
    fields[index] = draw(values)
    if fields[index] == "":
        fields[index + 1] = ""  # no latitude and no hemisphere, on a sentence that says "fix"
    return "out_of_range", _join(fields, draw(endings))


@st.composite
def overlong(draw: st.DrawFn) -> tuple[str, str]:
    length = draw(st.integers(MAX_LINE + 1, 5000))
    text = draw(st.sampled_from(["$GPGGA,", "$GPTXT,01,01,02,", "$PUBX,00,"]))
    filler = draw(st.sampled_from(["1,", "a", "9.99,", " "]))
    body = (text + filler * length)[:length - 3] + "*00"
    return "overlong", body + draw(st.sampled_from(["\r\n", "\n", "\r", ""]))


whole_bad_sentences = st.one_of(checksum_errors(), without_checksum(), parse_errors(), unknown_types(),
                                out_of_range(), overlong())
"""Bad sentences that end themselves (a line ending), so they may go anywhere between lines."""
bad_sentences = whole_bad_sentences | truncated()

UBX = st.builds(lambda cls, payload: b"\xb5\x62" + bytes([cls, 0x07]) + len(payload).to_bytes(2, "little")
                + payload + b"\x00\x00", st.integers(0, 255), st.binary(max_size=100))
RTCM = st.builds(lambda payload: b"\xd3" + len(payload).to_bytes(2, "big") + payload + b"\x00\x00\x00",
                 st.binary(max_size=100))
noise = st.one_of(st.binary(max_size=300), UBX, RTCM,
                  st.sampled_from([b"\r", b"\n", b"\r\r\n\n", b"   ", b"\x00" * 64]),
                  st.text(max_size=200).map(lambda t: t.encode("utf-8")))


# --- properties -------------------------------------------------------------------------------

def test_the_generators_cover_every_bad_kind() -> None:
    assert {"checksum_error", "no_checksum", "truncated", "parse_error", "unknown_type", "out_of_range",
            "overlong"} == set(BAD_KINDS)


@FUZZ
@given(st.data(), bad_sentences)
def test_each_generated_bad_sentence_is_counted_as_its_kind_and_changes_nothing_else(
        data: st.DataObject, bad: tuple[str, str]) -> None:
    kind, line = bad
    ending = data.draw(endings)
    lines = [line for i in range(4) for line in epoch_lines(i, ending)]
    at = data.draw(st.integers(0, len(lines) - 1))  # always before a valid line (ends a truncated one)
    clean, _ = read("".join(lines).encode())
    epochs, reader = read("".join(lines[:at] + [line] + lines[at:]).encode("latin-1"))
    assert epochs == clean
    assert reader.stats.bad_by_kind == {k: int(k == kind) for k in BAD_KINDS}, (kind, line)


gap = st.tuples(st.lists(noise, max_size=2), st.lists(whole_bad_sentences, max_size=2),
                st.lists(truncated(), max_size=1))
"""What goes between two valid lines: noise, whole bad sentences, then perhaps one sentence
cut short by the next line's '$'."""


@FUZZ
@given(endings, st.sampled_from(["GP", "GN", "GL"]), st.dictionaries(st.integers(0, 23), gap, max_size=8),
       st.lists(st.integers(1, 400), max_size=30))
def test_garbage_between_valid_sentences_leaves_their_epochs_unchanged(
        ending: str, talker: str,
        gaps: dict[int, tuple[list[bytes], list[tuple[str, str]], list[tuple[str, str]]]],
        chunks: list[int]) -> None:
    lines = [line for i in range(6) for line in epoch_lines(i, ending, talker)]
    clean, _ = read("".join(lines).encode())
    stream, expected = b"", Counter[str]()
    for i, line in enumerate(lines):
        gap_noise, gap_bad, gap_cut = gaps.get(i, ([], [], []))
        stream += b"".join(gap_noise) + "".join(b for _, b in gap_bad + gap_cut).encode("latin-1")
        stream += line.encode()
        expected.update(k for k, _ in gap_bad + gap_cut)
    epochs, reader = read(stream, chunks)
    assert epochs == clean
    for kind, count in expected.items():  # noise may add bad sentences of its own, never hide ours
        assert reader.stats.bad_by_kind[kind] >= count, (kind, reader.stats.bad_by_kind)


@FUZZ
@given(st.binary(max_size=3000), st.lists(st.integers(1, 500), max_size=20))
def test_arbitrary_bytes_in_any_chunks_never_raise_and_read_as_when_whole(
        data: bytes, chunks: list[int]) -> None:
    whole, reader_whole = read(data)
    chunked, reader_chunked = read(data, chunks)
    assert chunked == whole
    assert reader_chunked.stats == reader_whole.stats
    assert len(reader_whole.stats.examples) <= len(BAD_KINDS)


@FUZZ
@given(st.lists(st.text(string.printable, max_size=200), max_size=40))
def test_arbitrary_printable_lines_never_raise(lines: list[str]) -> None:
    data = "".join("$" + line + "\r\n" for line in lines).encode()
    _, reader = read(data)
    assert sum(reader.stats.sentences.values()) + reader.stats.bad_sentences <= len(lines) + data.count(b"$")


# --- a seeded corpus, for a reproducible count --------------------------------------------------

CORPUS_SEED = 20261214
CORPUS_PIECES = 20_000


def garbage_corpus(seed: int, pieces: int) -> list[tuple[str | None, bytes]]:
    """(kind or None for noise, bytes): bad sentences of every kind and binary noise, seeded."""
    rng = random.Random(seed)
    valid = [line for i in range(20) for line in epoch_lines(i, "\r\n")]
    out: list[tuple[str | None, bytes]] = []
    for _ in range(pieces):
        line = rng.choice(valid).rstrip()
        fields = _fields(line)
        roll = rng.randrange(9)
        if roll == 0:
            wrong = (int(line[-2:], 16) + rng.randint(1, 255)) % 256
            out.append(("checksum_error", f"{line[:-2]}{wrong:02X}\r\n".encode()))
        elif roll == 1:
            out.append(("no_checksum", (line.split("*")[0] + "\n").encode()))
        elif roll == 2:
            out.append(("truncated", line[:rng.randint(7, len(line) - 3)].encode()))
        elif roll == 3:
            out.append(("parse_error", _join(fields[:rng.randint(1, 6)] if "GSV" not in line
                                             else ["GPGGA", "1"]).encode()))
        elif roll == 4:
            out.append(("overlong", ("$GPTXT," + "x" * rng.randint(MAX_LINE, 3000) + "\r").encode()))
        elif roll == 5 and ("RMC" in line or "GGA" in line):
            # latitude 95 degrees or 75 minutes, speed NaN or a million knots, HDOP NaN, altitude inf
            index, value = rng.choice([(3, "9512.000"), (3, "4875.000"), (7, "nan"), (7, "1000000.0")]
                                      if "RMC" in line else [(2, "9512.000"), (8, "nan"), (9, "inf")])
            fields[index] = value
            out.append(("out_of_range", _join(fields).encode()))
        elif roll == 6:
            out.append(("unknown_type", _join(["GPQQQ", str(rng.random())]).encode()))
        else:
            size = rng.choice([1, 8, 64, 512, 4096])
            out.append((None, bytes(rng.randrange(256) for _ in range(size)).replace(b"$", b"#")))
    return out


def test_a_seeded_corpus_of_garbage_between_a_drive_is_counted_and_the_drive_still_reads() -> None:
    corpus = garbage_corpus(CORPUS_SEED, CORPUS_PIECES)
    epochs_n = len(corpus) // 4
    lines = [line for i in range(epochs_n) for line in epoch_lines(i, "\r\n")]
    clean, _ = read("".join(lines).encode())
    parts = []
    for line, (_, piece) in zip(lines, corpus + [(None, b"")] * (len(lines) - len(corpus)), strict=True):
        parts += [piece, line.encode()]
    stream = b"".join(parts)
    rng = random.Random(CORPUS_SEED)
    reader = NmeaReader()
    epochs: list[GpsEpoch] = []
    pos, peak = 0, 0
    while pos < len(stream):
        size = rng.randint(1, 4096)
        epochs += reader.feed(stream[pos:pos + size], 0.0)
        pos += size
        peak = max(peak, reader.buffered_bytes)
    epochs += reader.flush(math.inf)
    expected = Counter(kind for kind, _ in corpus if kind is not None)
    print(f"NMEA corpus: {len(corpus)} garbage pieces ({sum(expected.values())} bad sentences, "
          f"{len(corpus) - sum(expected.values())} binary), {len(stream)} bytes, {len(lines)} valid lines")
    assert epochs == clean and len(epochs) == epochs_n
    assert reader.stats.bad_by_kind == {k: expected[k] for k in BAD_KINDS}
    assert peak <= MAX_LINE
    assert len(reader.stats.sentences) <= MAX_SENTENCE_NAMES + 1


# --- bounded memory -------------------------------------------------------------------------------

def test_made_up_proprietary_names_cannot_grow_the_counters_without_bound() -> None:
    names = [a + b + c for a in string.ascii_uppercase for b in string.ascii_uppercase for c in "ABC"]
    data = "".join(with_checksum(f"P{name},1") for name in names).encode()
    epochs, reader = read(data)
    assert len(reader.stats.sentences) == MAX_SENTENCE_NAMES + 1
    assert sum(reader.stats.sentences.values()) == len(names)
    assert reader.stats.sentences[OTHER_SENTENCES] == len(names) - MAX_SENTENCE_NAMES


def test_ten_megabytes_without_a_line_ending_hold_at_most_one_line() -> None:
    reader = NmeaReader()
    reader.feed(b"$GPGGA,", 0.0)
    for block in range(100):
        reader.feed(bytes([0x31 + block % 9]) * 100_000, 0.0)
        assert reader.buffered_bytes <= MAX_LINE
    assert reader.stats.overlong == 1


def test_one_utc_time_repeated_forever_keeps_an_epoch_bounded() -> None:
    line = epoch_lines(0, "\r\n")[2].encode()
    epochs, _ = read(line * 5000)
    assert all(len(e.raw_lines) <= MAX_PARTS_PER_EPOCH for e in epochs)


@pytest.mark.parametrize("ending", ["\r", "\n"])
def test_cr_only_and_lf_only_streams_with_garbage_read_the_same(ending: str) -> None:
    lines = [line for i in range(5) for line in epoch_lines(i, ending)]
    clean, _ = read("".join(lines).replace(ending, "\r\n").encode())
    dirty = ending.join(["\x00\xb5\x62junk", *[x.rstrip(ending) for x in lines]]) + ending
    epochs, reader = read(dirty.encode("latin-1"))
    assert [e.utc_time_s for e in epochs] == [e.utc_time_s for e in clean]
    assert [e.lat_deg for e in epochs] == [e.lat_deg for e in clean]
