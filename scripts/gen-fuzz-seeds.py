#!/usr/bin/env python3
"""Writes the seed corpus of the fuzz targets (fuzz/corpus/<target>/). The first byte of each
seed picks the chunk size the target feeds the decoder with (1 + byte % 64)."""
import pathlib
import struct

root = pathlib.Path(__file__).resolve().parent.parent / "fuzz" / "corpus"


def hmr_ascii(x, y, z):
    def field(v):
        m = abs(v)
        digits = f"{m:05d}"
        out, leading = [], True
        for i, d in enumerate(digits):
            if d != "0" or i == 4:
                leading = False
            out.append(" " if leading else d)
        s = ("-" if v < 0 else " ") + out[0] + out[1] + "," + "".join(out[2:])
        return s
    return (field(x) + "  " + field(y) + "  " + field(z) + "  \r").encode()


def hmr_bin(x, y, z):
    return struct.pack(">hhh", x, y, z) + b"\r"


def imu(words, length=18):
    body = struct.pack(">8H", *[w & 0xFFFF for w in words]) if length == 18 else bytes(
        (i * 7) & 0xFF for i in range(length - 2))
    return b"\xff" + body + bytes([sum(body) & 0xFF])


hmr = {
    "real_lines": b"\x00" + b"- 4,030    2,778    3,589  \r" * 3,
    "busy_link": b"\x05" + b"- 4,030    2,778    3,589  \r- 4,030   3,590  \r"
    b"- 4,030 ,030    2,776    3,589  \r- 4,031    2,777    3,588  \r",
    "datasheet_table": b"\x10" + b"".join(hmr_ascii(v, -v, 0) for v in (30000, 22500, 15000, 7500, 0)),
    "binary_cr_in_data": b"\x01" + b"".join(hmr_bin(0x0D0D, 13, -0x0D00) for _ in range(6)),
    "binary_midframe": b"\x02" + hmr_bin(1, 2, 3)[3:] + b"".join(hmr_bin(k, 0x0D0D, -k) for k in range(8)),
    "switch_to_binary": b"\x07" + hmr_ascii(1, 2, 3) * 2 + b"*00WE\rOK\r*00B\rBINARY ON\r"
    + b"".join(hmr_bin(-15000, 15000, 30001) for _ in range(4)),
    "saturated_and_out_of_range": b"\x3f" + hmr_ascii(-32768, 32767, 30001) + b" 99,999    2,778    3,589  \r",
    "crlf": b"\x04" + (hmr_ascii(5, 500, 5000) + b"\n") * 3,
    "replies": b"\x00OK\rASCII ON\rID= 05\rBAUD= 19,200\r\x1b",
}
xbow = {
    "scaled_level": b"\x00" + b"".join(imu([0, 0, 0, 0, 0, 10923, 1587, 60000 - 250 * k]) for k in range(4)),
    "header_bytes_in_data": b"\x01" + imu([0xFFFF, 0xFF, 0xFF00, 0xFFFF, 0xFFFF, 0x7FFF, 0xFFFF, 0xFF00]) * 4,
    "ping_and_mode_replies": b"\x02HC" + imu([1, 2, 3, 4, 5, 6, 7, 8]) * 3,
    "bad_checksum": b"\x03" + imu([9] * 8)[:-1] + b"\x00" + imu([9] * 8),
    "ahrs_24": b"\x11" + imu(None, 24) * 4 + imu([1] * 8) * 2,
    "vg_22_and_30": b"\x09" + imu(None, 22) * 3 + imu(None, 30) * 3,
    "truncated": b"\x00" + imu([3] * 8) + imu([4] * 8)[:11],
    "serial_reply": b"\x05\xff\x01\x02\x03\x04\x0a" + imu([2] * 8),
}
for target, seeds in (("hmr2300", hmr), ("xbow", xbow)):
    d = root / target
    d.mkdir(parents=True, exist_ok=True)
    for name, data in seeds.items():
        (d / name).write_bytes(data)
    print(f"{target}: {len(seeds)} seeds in {d}")
