"""adsim.Emulator: emulated devices on pseudo-terminals answer as the real units do.

User code opens the ports as serial ports; here they are opened raw with the standard library
(a pseudo-terminal has no baud rate) and the answers are read with adsim's own decoders.
"""

from __future__ import annotations

import os
import select
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import adsim

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="pseudo-terminals are POSIX")


class Port:
    """A device port opened raw, with reads that wait at most `timeout` seconds."""

    def __init__(self, path: str) -> None:
        import tty

        self.fd = os.open(path, os.O_RDWR | os.O_NOCTTY)
        tty.setraw(self.fd)

    def write(self, data: bytes) -> None:
        os.write(self.fd, data)

    def read_until(self, done: Callable[[bytes], bool], timeout: float = 3.0) -> bytes:
        got = b""
        end = time.monotonic() + timeout
        while not done(got):
            left = end - time.monotonic()
            if left <= 0:
                break
            ready, _, _ = select.select([self.fd], [], [], left)
            if ready:
                got += os.read(self.fd, 4096)
        return got

    def close(self) -> None:
        os.close(self.fd)


def test_the_emulated_devices_answer_with_the_protocols_of_the_decoders(tmp_path: Path) -> None:
    with adsim.Emulator("table", seed=3, speed=1.0, record_dir=tmp_path) as emu:
        assert emu.running
        paths = emu.paths
        assert sorted(paths) == ["gps", "imu", "mag"]
        assert all(os.path.exists(p) for p in paths.values())

        # IMU400: powers up polled and silent; R is answered H, c (scaled mode) C, G one packet.
        imu = Port(paths["imu"])
        imu.write(b"R")
        assert imu.read_until(lambda g: b"H" in g) == b"H"
        imu.write(b"c")
        assert imu.read_until(lambda g: b"C" in g) == b"C"
        imu.write(b"G")
        packet = imu.read_until(lambda g: len(g) >= 18)
        frames = adsim.Imu400Decoder().feed(packet)
        assert frames["errors"] == []
        f = frames["specific_force_mps2"][0]
        # The table at rest or slowly tilting: the accelerometer reads about g, give or take
        # its true bias (sigma 0.05 g per axis) and scale factors (sigma 1 %).
        assert 8.0 < np.linalg.norm(f) < 11.6, f
        imu.close()

        # HMR2300: *99ID= answered ID= 00; *00P one 28-byte ASCII line of the true field.
        mag = Port(paths["mag"])
        mag.write(b"*99ID=\r")
        assert mag.read_until(lambda g: g.endswith(b"\r")) == b"ID= 00\r"
        mag.write(b"*00A\r")  # write-protected: WE first
        assert mag.read_until(lambda g: g.endswith(b"\r")) == b"WE OFF\r"
        mag.write(b"*00P\r")
        line = mag.read_until(lambda g: g.endswith(b"\r"))
        frames = adsim.Hmr2300Decoder().feed(line)
        assert frames["errors"] == [] and len(frames["field_nt"]) == 1
        # IGRF near INPE is about 23 000 nT; the sensor's true bias (up to ~15 000 nT) adds.
        assert 5_000 < np.linalg.norm(frames["field_nt"][0]) < 60_000
        mag.close()

        # Z-12: streams GGA, GSA and $PASHR,POS once a second from power-up.
        gps = Port(paths["gps"])
        text = gps.read_until(lambda g: b"$PASHR,POS" in g and g.endswith(b"\n"), timeout=4.0)
        decoder = adsim.Z12Decoder()
        out = decoder.feed(text)
        assert out["errors"] == []
        fixes = out["fixes"] + decoder.finish()["fixes"]
        # The table stands at INPE (23.2 deg S).
        assert fixes and all(abs(f["lat_deg"] + 23.2) < 0.05 for f in fixes), fixes
        gps.close()
    assert not emu.running
    assert emu.paths == {}
    emu.stop()  # again: nothing to do
    # What the IMU sent is what was recorded as sent.
    assert (tmp_path / "imu.out").read_bytes() == b"HC" + packet


def test_bad_options_are_value_errors() -> None:
    with pytest.raises(ValueError, match="scenario"):
        adsim.Emulator("moon")
    with pytest.raises(ValueError, match="devices"):
        adsim.Emulator(devices=["gyro"])
    with pytest.raises(ValueError, match="speed"):
        adsim.Emulator(speed=0.0)


def test_a_short_run_ends_by_itself() -> None:
    emu = adsim.Emulator("table", devices=["gps"], duration=1.0, speed=4.0)
    deadline = time.monotonic() + 10
    while emu.running and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not emu.running
    emu.stop()
    assert "Emulator" in repr(emu)


def test_the_faults_of_the_command_line_emulator_are_there_too(tmp_path: Path) -> None:
    """Unplug (under another name), power cycle and a wrong baud rate, as `adsim emulate`."""
    import termios

    links = tmp_path / "ports"
    with adsim.Emulator(
        "table",
        seed=3,
        link_dir=links,
        unplug=["gps:0.5:1:renamed"],
        power_cycle=["mag:0.5:0.5"],
        baud={"imu": 9600},
        line_noise=0.0,
        linger=0.2,
    ) as emu:
        before = emu.paths
        assert os.readlink(links / "gps") == before["gps"]
        # Opened now: making a port raw flushes what it holds.
        mag = Port(before["mag"])

        # The Z-12 unplugged: gone, link and all, then back under another name.
        deadline = time.monotonic() + 5
        while "gps" in emu.paths and time.monotonic() < deadline:
            time.sleep(0.02)
        assert "gps" not in emu.paths and not os.path.lexists(links / "gps")
        while "gps" not in emu.paths and time.monotonic() < deadline:
            time.sleep(0.02)
        after = emu.paths["gps"]
        assert after != before["gps"] and os.readlink(links / "gps") == after
        assert any("gps" in line and "unplugged" in line for line in emu.log), emu.log

        # The HMR2300 switched off and on meanwhile: its start-up text on the same port.
        text = mag.read_until(lambda g: b"BAUD=" in g and g.endswith(b"\r"), timeout=4.0)
        assert b"BAUD= 9600" in text, text
        mag.close()

        # The IMU400 at 9600 baud: a host at its usual 38 400 reads its answer as garbage,
        # at 9600 as it was sent.
        imu = Port(before["imu"])

        def at(baud: int) -> bytes:
            attrs = termios.tcgetattr(imu.fd)
            speed = getattr(termios, f"B{baud}")
            attrs[4] = attrs[5] = speed
            termios.tcsetattr(imu.fd, termios.TCSANOW, attrs)
            imu.write(b"R")
            return imu.read_until(lambda g: len(g) >= 1, timeout=2.0)

        assert at(9600) == b"H"
        assert at(38400) != b"H"
        imu.close()


@pytest.mark.parametrize(
    "kwargs, word",
    [
        ({"unplug": ["gps:1"]}, "unplug"),
        ({"unplug": ["moon:1:1"]}, "unplug"),
        ({"unplug": "gps:1:1"}, "unplug"),
        ({"power_cycle": ["imu:1:1:renamed"]}, "power_cycle"),
        ({"power_cycle": ["imu:-1:1"]}, "power_cycle"),
        ({"baud": {"gyro": 9600}}, "baud"),
        ({"baud": {"gps": 0}}, "baud"),
        ({"line_noise": 1.5}, "line_noise"),
        ({"linger": -1.0}, "linger"),
    ],
)
def test_bad_fault_options_are_errors_naming_the_argument(kwargs: dict, word: str) -> None:
    with pytest.raises((ValueError, TypeError), match=word):
        adsim.Emulator("table", **kwargs)
