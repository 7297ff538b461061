"""Write the NMEA fixtures of this folder: ``python tests/data/nmea/make_nmea_fixtures.py``.

Deterministic (no randomness, fixed start times): running it again gives the same bytes, which
tests/test_nmea.py checks. What each file holds, and what the reader must make of it, is in
README.md next to this script.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable
from datetime import UTC, datetime, timedelta
from pathlib import Path

from gpsguard_tools.nmea_writer import format_gga, format_rmc, format_vtg, with_checksum

HERE = Path(__file__).resolve().parent
EARTH_RADIUS_M = 6_371_000.0

GPS_SATS = ("02", "05", "12", "13", "15", "18", "20", "25", "29")
GLONASS_SATS = ("65", "66", "72", "81", "82")


def _gsv(talker: str, sats: tuple[str, ...], step: int) -> list[str]:
    """GSV sentences (four satellites each) with made-up elevation, azimuth and SNR."""
    pages = [sats[i:i + 4] for i in range(0, len(sats), 4)]
    lines = []
    for page_no, page in enumerate(pages, start=1):
        blocks = [f"{sv},{(17 * int(sv) + step) % 80 + 5:02d},{(37 * int(sv)) % 360:03d},"
                  f"{30 + int(sv) % 20:02d}" for sv in page]
        lines.append(with_checksum(f"{talker}GSV,{len(pages)},{page_no},{len(sats):02d}," + ",".join(blocks)))
    return lines


def _gsa(sats: tuple[str, ...], fix: bool) -> str:
    used = list(sats if fix else ()) + [""] * (12 - (len(sats) if fix else 0))
    dops = "1.20,0.80,0.90" if fix else "99.99,99.99,99.99"
    return with_checksum(f"GNGSA,A,{3 if fix else 1}," + ",".join(used) + f",{dops}")


def _position_fields(gga: str) -> str:
    """'lat,N,lon,E' as written in a GGA sentence."""
    return ",".join(gga.split(",")[2:6])


def _hhmmss(t: datetime, decimals: int = 2) -> str:
    fraction = f"{t.microsecond / 1e6:.{decimals}f}"[1:]
    return f"{t:%H%M%S}{fraction}"


def ublox_10hz() -> bytes:
    """u-blox M8-like: GN talker, 10 Hz, TXT banner, 3 epochs without a fix, epochs 25-26 lost."""
    start = datetime(2024, 5, 1, 9, 30, 0, tzinfo=UTC)
    lines = [with_checksum(body) for body in (
        "GNTXT,01,01,02,u-blox AG - www.u-blox.com", "GNTXT,01,01,02,HW UBX-M8030 00080000",
        "GNTXT,01,01,02,ROM CORE 3.01 (107888)", "GNTXT,01,01,02,PROTVER=18.00")]
    lat, lon = 48.137154, 11.576124
    for i in range(40):
        t = start + timedelta(milliseconds=100 * i)
        fix = i >= 3
        speed = 12.0 + 3.0 * i / 40
        course = 75.0 + 0.125 * i
        if fix:
            lat += speed * 0.1 * math.cos(math.radians(course)) / EARTH_RADIUS_M * 180 / math.pi
            lon += (speed * 0.1 * math.sin(math.radians(course))
                    / (EARTH_RADIUS_M * math.cos(math.radians(lat))) * 180 / math.pi)
        if i in (25, 26):
            continue
        if fix:
            gga = format_gga(t, lat, lon, satellites=14, hdop=0.8, altitude_m=519.3, talker="GN",
                             minute_decimals=5)
            lines += [format_rmc(t, lat, lon, speed, course, talker="GN", minute_decimals=5),
                      format_vtg(speed, course, talker="GN"), gga,
                      _gsa(GPS_SATS, True), _gsa(GLONASS_SATS, True),
                      *_gsv("GP", GPS_SATS, i), *_gsv("GL", GLONASS_SATS, i),
                      with_checksum(f"GNGLL,{_position_fields(gga)},{_hhmmss(t)},A,A")]
        else:
            lines += [format_rmc(t, None, None, None, None, fix_valid=False, talker="GN"),
                      format_vtg(None, None, fix_valid=False, talker="GN"),
                      format_gga(t, None, None, fix_valid=False, satellites=0, hdop=99.99,
                                 altitude_m=None, talker="GN"),
                      _gsa(GPS_SATS, False), with_checksum("GPGSV,1,1,00"),
                      with_checksum(f"GNGLL,,,,,{_hhmmss(t)},V,N")]
        if i % 10 == 0:
            status = "G3" if fix else "NF"
            lines += [with_checksum(f"PUBX,00,{_hhmmss(t)},,,,,0.0,{status},5.1,7.2,0.000,0.00,"
                                    "0.000,,0.80,1.20,0.90,9,0,0"),
                      with_checksum(f"PUBX,04,{_hhmmss(t)},{t:%d%m%y},{t.hour * 3600 + 1800:.2f},"
                                    "2312,18,-12345,21.500,15")]
    return "".join(lines).encode("ascii")


def sirf_1hz() -> bytes:
    """SiRF III-like: GP talker, 1 Hz, CR-only endings, $PSRF at boot, GSV every 5 s, west longitude."""
    start = datetime(2024, 5, 1, 16, 12, 29, 487_000, tzinfo=UTC)
    lines = [with_checksum("PSRF150,1"), with_checksum("PSRFTXT,Version:GSW3.2.4_3.1.00.12-SDK003P1.00a"),
             with_checksum("PSRFTXT,TOW:  58349")]
    lat, lon = 37.387458, -121.972360
    for i in range(12):
        t = start + timedelta(seconds=i)
        fix = i not in (6, 7)
        lat += 8.0e-5
        hhmmss = _hhmmss(t, 3)
        if fix:
            pos = f"{int(lat):02d}{(lat % 1) * 60:07.4f},N,{int(-lon):03d}{((-lon) % 1) * 60:07.4f},W"
            lines.append(with_checksum(f"GPGGA,{hhmmss},{pos},1,07,1.0,9.0,M,,,,0000"))
        else:
            lines.append(with_checksum(f"GPGGA,{hhmmss},,,,,0,00,,,M,,,,0000"))
        lines.append(with_checksum("GPGSA,A,3,07,02,26,27,09,04,15,,,,,,1.8,1.0,1.5" if fix
                                   else "GPGSA,A,1,,,,,,,,,,,,,,,"))
        if i % 5 == 0:
            lines += _gsv("GP", ("07", "02", "26", "27", "09", "04", "15", "08", "10", "13"), i)
        if fix:
            lines.append(with_checksum(f"GPRMC,{hhmmss},A,{pos},0.13,309.62,{t:%d%m%y},,"))
        else:
            lines.append(with_checksum(f"GPRMC,{hhmmss},V,,,,,,,{t:%d%m%y},,"))
        if i == 4:
            lines[-1] = "  " + lines[-1]
            lines.append("\r\n")
    return b"\x00\x00" + "".join(lines).replace("\r\n", "\r").encode("ascii")


def _good_pair(t: datetime) -> tuple[str, str]:
    lat, lon = 48.117300 + t.second * 1e-4, 11.516667
    return (format_rmc(t, lat, lon, 8.0, 90.0, minute_decimals=5),
            format_gga(t, lat, lon, satellites=9, hdop=0.9, altitude_m=545.4, minute_decimals=5))


def _edit(line: str, edit: Callable[[str], str]) -> str:
    """Change a sentence's body and give it a correct checksum again."""
    return with_checksum(edit(line[1:line.index("*")]))


def _field(line: str, index: int, value: str, count: int = 1) -> str:
    """Set ``count`` fields from ``index`` (0 = the address) to ``value``."""
    def set_fields(body: str) -> str:
        fields = body.split(",")
        fields[index:index + count] = [value] * count
        return ",".join(fields)
    return _edit(line, set_fields)


UBX_NAV = b"\xb5\x62\x01\x07\x08\x00\x24\x00\x11\x22\x33\x44\x55\x66\x9a\xbc"
UBX_ACK = b"\xb5\x62\x05\x01\x02\x00\x06\x01\x0f\x38"
RTCM3 = b"\xd3\x00\x04\x4c\xe0\x00\x80\xed\xed\xd6"


def dirty() -> bytes:
    """Good 1 Hz RMC+GGA epochs at 08:00:00-08:00:18 with every kind of bad input in between."""
    start = datetime(2024, 5, 1, 8, 0, 0, tzinfo=UTC)
    rmc, gga = zip(*(_good_pair(start + timedelta(seconds=s)) for s in range(19)), strict=True)
    parts: list[bytes | str] = [
        rmc[0], gga[0],
        b"\x00\x00\xff\xfe", UBX_NAV,
        rmc[1][:-4] + ("00" if rmc[1][-4:-2] != "00" else "11") + "\r\n", gga[1],  # checksum_error
        RTCM3,
        rmc[2].split("*")[0] + "\n", gga[2].replace("\r\n", "\n"),  # no_checksum
        rmc[3][:26], gga[3],  # truncated: cut by the next '$'
        rmc[4].rstrip() + gga[4].replace("\r\n", "\r"),  # two sentences without a line ending between
        _field(rmc[5], 3, "9512.00000"), gga[5],  # out_of_range: latitude 95 degrees
        _field(rmc[6], 7, "999.0"), gga[6],  # out_of_range: 514 m/s
        _field(rmc[7], 7, "nan"), gga[7],  # out_of_range: NaN speed
        rmc[8], _field(gga[8], 7, "x9"),  # parse_error: satellites not a number
        _field(rmc[9], 3, "", count=4), gga[9],  # out_of_range: status A without a position
        _edit(rmc[10], lambda body: ",".join(body.split(",")[:6])), gga[10],  # parse_error: 5 fields
        with_checksum("GPXYZ,1,2,3"),  # unknown_type
        "$GPGGA," + "1," * 70 + "1*00\r\n",  # overlong
        "hello world\r\n",
        rmc[11], gga[11],
        with_checksum("PGRME,15.0,M,45.0,M,25.0,M"),
        rmc[12][:22], UBX_ACK, gga[12],  # truncated: cut by binary
        _field(_field(rmc[13], 2, "V"), 12, "N"), _field(_field(gga[13], 6, "0"), 2, "", count=4),
        _field(rmc[14], 12, "E"), _field(gga[14], 6, "6"),  # dead reckoning: not a usable fix
        _field(rmc[15], 1, "0800x5.00"), gga[15],  # parse_error: time
        rmc[16], gga[16][:-4] + gga[16][-4:-2].lower() + "\r\n",  # lower-case checksum: fine
        rmc[17], gga[17], rmc[18], gga[18],
    ]
    return b"".join(p if isinstance(p, bytes) else p.encode("ascii") for p in parts)


FIXTURES: dict[str, Callable[[], bytes]] = {
    "ublox_10hz.nmea": ublox_10hz, "sirf_1hz.nmea": sirf_1hz, "dirty.nmea": dirty,
}


def main() -> int:
    for name, make in FIXTURES.items():
        (HERE / name).write_bytes(make())
        print(HERE / name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
