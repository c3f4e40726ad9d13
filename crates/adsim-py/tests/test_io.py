"""Run files and device decoders: adsim.read_run against what `adsim export` writes for the same
simulated run, adsim.attitude against `adsim attitude`, decoders against the run's decoded
channels, and the errors (missing, truncated, foreign files; bad bytes)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np
import pytest

import adsim
from conftest import run_cli

# `adsim attitude -o x.csv` prints angles with 5 decimals
CSV_DEG = 0.5e-5 + 1e-9


def export(cli: Path, run: Path, topic: str) -> dict[str, np.ndarray]:
    text = run_cli(cli, "export", run, "--topic", topic, "--format", "csv")
    rows = list(csv.DictReader(io.StringIO(text)))
    assert rows, topic
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        values = [r[key] for r in rows]
        if key.endswith("_ns"):
            out[key] = np.array([int(v) for v in values], dtype=np.int64)
        elif values[0] in ("true", "false"):
            out[key] = np.array([v == "true" for v in values])
        else:
            out[key] = np.array([float(v) if v != "" else np.nan for v in values])
    return out


def columns(table: dict[str, np.ndarray], name: str, n: int) -> np.ndarray:
    return np.stack([table[f"{name}[{i}]"] for i in range(n)], axis=1)


def test_read_run_matches_cli_export(adsim_cli: Path, table_run: Path) -> None:
    run = adsim.read_run(table_run)
    assert run.truncated is None
    assert run.bad_messages == []
    mag = export(adsim_cli, table_run, "/mag")
    assert len(run.mag) == len(mag["log_time_ns"]) > 1000
    assert np.array_equal(run.mag.log_time_ns, mag["log_time_ns"])
    # the CLI prints the shortest decimal that reads back as the same float64: exact equality
    assert np.array_equal(run.mag.field_nt, columns(mag, "field_nt", 3))
    assert np.array_equal(run.mag.counts, columns(mag, "counts", 3))
    assert run.mag.counts.dtype == np.int16
    imu = export(adsim_cli, table_run, "/imu")
    assert np.array_equal(run.imu.log_time_ns, imu["log_time_ns"])
    assert np.array_equal(run.imu.specific_force_mps2, columns(imu, "specific_force_mps2", 3))
    assert np.array_equal(run.imu.rate_rps, columns(imu, "rate_rps", 3))
    assert np.array_equal(run.imu.temperature_c, imu["temperature_c"])
    assert np.array_equal(run.imu.counter, imu["counter"].astype(np.uint16))
    gps = export(adsim_cli, table_run, "/gps/fix")
    assert np.array_equal(run.gps.log_time_ns, gps["log_time_ns"])
    assert np.array_equal(run.gps.publish_time_ns, gps["publish_time_ns"])
    for name in ["lat_deg", "lon_deg", "height_m", "pdop"]:
        assert np.array_equal(run.gps[name], gps[name], equal_nan=True), name
    assert np.array_equal(run.gps.usable, gps["usable"])


def test_run_extras_and_pandas(table_run: Path) -> None:
    run = adsim.read_run(table_run)
    assert set(run.raw) == {"mag", "imu", "gps"}
    times, chunks = run.raw["mag"]
    assert times.dtype == np.int64 and len(times) == len(chunks) > 0
    assert all(isinstance(c, bytes) for c in chunks)
    assert "calibration" in run.truth
    assert "truth_calibration.json" in run.attachments
    assert "run" in run.metadata
    assert "field_nt" in run.mag.keys()
    with pytest.raises(AttributeError, match="no column"):
        run.mag.nonexistent
    pd = pytest.importorskip("pandas")
    frames = run.to_pandas()
    mag = frames["mag"]
    assert isinstance(mag, pd.DataFrame)
    assert len(mag) == len(run.mag)
    assert list(mag.columns[:4]) == ["log_time_ns", "field_nt_x", "field_nt_y", "field_nt_z"]
    assert str(mag.index.tz) == "UTC"
    assert mag.index[0].value == run.mag.log_time_ns[0]
    assert len(frames["attitude_calibrated"]) == 0  # a simulated run has no attitude channels
    assert len(frames["attitude_filtered"]) == 0
    assert set(frames) == {
        "mag",
        "imu",
        "gps",
        "attitude_uncalibrated",
        "attitude_calibrated",
        "attitude_filtered",
    }


def test_raw_buffers_are_the_chunks_the_mcap_package_reads(table_run: Path) -> None:
    """raw_buffers (one buffer + offsets per device) and raw (a bytes object per chunk) hold
    the chunks the `mcap` package reads from the file (JSON with base64 data), in order."""
    import base64
    import json

    from mcap.reader import make_reader

    expected: dict[str, dict[str, tuple[list[int], list[bytes]]]] = {"raw": {}, "tx": {}}
    with open(table_run, "rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages():
            parts = channel.topic.strip("/").split("/")
            if len(parts) == 2 and parts[1] in ("raw", "tx"):
                times, chunks = expected[parts[1]].setdefault(parts[0], ([], []))
                times.append(message.log_time)
                chunks.append(base64.b64decode(json.loads(message.data)["data"]))
    run = adsim.read_run(table_run)
    for kind, buffers, lists in [
        ("raw", run.raw_buffers, run.raw),
        ("tx", run.tx_buffers, run.tx),
    ]:
        assert set(buffers) == set(lists) == set(expected[kind]), kind
        for device, (times, chunks) in expected[kind].items():
            t, data, offsets = buffers[device]
            assert t.dtype == np.int64 and offsets.dtype == np.int64
            assert list(t) == times
            assert offsets.shape == (len(chunks) + 1,) and offsets[0] == 0
            assert offsets[-1] == len(data)
            assert [data[a:b] for a, b in zip(offsets[:-1], offsets[1:])] == chunks
            assert data == b"".join(chunks)
            list_times, list_chunks = lists[device]
            assert list(list_times) == times and list_chunks == chunks
    assert set(run.raw) == {"mag", "imu", "gps"}
    # The lists are made once.
    assert run.raw is run.raw and run.truth is run.truth


def test_truth_is_what_json_loads_gives(table_run: Path, tmp_path: Path) -> None:
    """Run.truth (each channel's stored texts parsed at once, on the first look) equals
    Python's json.loads of each message the `mcap` package reads, types, key order and signs
    included, for a simulated run and for a foreign file's odd but valid JSON (an integer
    beyond 64 bits, escapes, duplicate keys, whitespace, a bare number)."""
    import json
    import math

    from mcap.reader import make_reader
    from mcap.writer import Writer

    def expected(path: Path) -> dict[str, list[tuple[int, object]]]:
        out: dict[str, list[tuple[int, object]]] = {}
        with open(path, "rb") as f:
            for _schema, channel, message in make_reader(f).iter_messages():
                if channel.topic.startswith("/truth/"):
                    value = json.loads(message.data)
                    out.setdefault(channel.topic[len("/truth/") :], []).append(
                        (message.log_time, value)
                    )
        return out

    def same(a: object, b: object) -> bool:
        if type(a) is not type(b):
            return False
        if isinstance(a, float):
            assert isinstance(b, float)
            return a == b and math.copysign(1, a) == math.copysign(1, b)
        if isinstance(a, dict):
            assert isinstance(b, dict)
            return list(a) == list(b) and all(same(a[k], b[k]) for k in a)
        if isinstance(a, (list, tuple)):
            assert isinstance(b, (list, tuple))
            return len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
        return a == b

    def same_channels(truth: dict[str, list[tuple[int, object]]], path: Path) -> None:
        want = expected(path)
        assert set(truth) == set(want)
        for suffix in want:
            assert same(truth[suffix], want[suffix]), suffix

    truth = adsim.read_run(table_run).truth
    assert {"attitude", "calibration"} <= set(truth)
    same_channels(truth, table_run)

    foreign = tmp_path / "foreign.mcap"
    texts = [
        b'{"n": 18446744073709551616, "x": [1, -0, -0.0, 1e300, 2.5e-320]}',
        rb'{"s": "\u00e9\n\"", "a": 1, "a": 2, "deep": [[[{"k": null}]]], "t": true}',
        b"  [ ]  ",
        b"12345678901234567890123",
    ]
    with open(foreign, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("adsim.Truth", "jsonschema", b"{}")
        for topic in ["/truth/odd", "/truth/plain"]:
            ch = w.register_channel(topic, "json", schema)
            plain = [b'{"x": [1, -0, -0.0, 1e300, 2.5e-320, 0.1]}', texts[1], texts[2]]
            for i, text in enumerate(texts if topic == "/truth/odd" else plain):
                w.add_message(ch, log_time=i, data=text, publish_time=i)
        w.finish()
    run = adsim.read_run(foreign)
    assert run.bad_messages == []
    same_channels(run.truth, foreign)
    assert run.truth["odd"][0][1]["n"] == 2**64


def test_bad_messages_name_the_message_and_its_place_whatever_is_looked_at_first(
    tmp_path: Path,
) -> None:
    """A corrupt raw, tx or truth message (decoded on the first look at raw, tx, truth or
    bad_messages) is skipped and listed in bad_messages by its topic and log time, in file order
    among the messages that fail while reading (a decoded channel's), the same list whichever
    attribute is looked at first; the good messages around it are all there."""
    import base64

    from mcap.writer import Writer

    def raw(chunk: bytes) -> bytes:
        return b'{"data":"' + base64.b64encode(chunk) + b'"}'

    messages = [
        ("/mag/raw", raw(b"first")),
        ("/truth/x", b'{"a":1}'),
        ("/truth/x", b'{"a":'),  # cut JSON
        ("/mag", b"{"),  # a decoded channel's: fails while reading
        ("/mag/raw", b'{"data":"!!"}'),  # not base64
        ("/gps/tx", b"[1]"),  # not raw bytes
        ("/truth/x", b"[2]"),
        ("/mag/raw", raw(b"last")),
        ("/mag", b"[]"),
    ]
    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start()
        schema = w.register_schema("adsim.Any", "jsonschema", b"{}")
        ids = {t: w.register_channel(t, "json", schema) for t, _ in dict(messages).items()}
        for i, (topic, data) in enumerate(messages):
            w.add_message(ids[topic], log_time=1000 + i, data=data, publish_time=1000 + i)
        w.finish()

    # the bad ones, by their index in the file
    expected = [
        f"bad message on {messages[i][0]} at log time {1000 + i} ns: " for i in [2, 3, 4, 5, 8]
    ]
    looks = ["bad_messages", "raw", "tx", "truth", "raw_buffers", "tx_buffers"]
    for first in looks:
        run = adsim.read_run(path)
        getattr(run, first)
        for name in looks:
            getattr(run, name)
        bad = run.bad_messages
        assert len(bad) == len(expected), (first, bad)
        for message, start in zip(bad, expected):
            assert message.startswith(start), (first, message)
        assert run.raw["mag"][1] == [b"first", b"last"]
        assert list(run.raw["mag"][0]) == [1000, 1007]
        assert set(run.tx) == {"gps"} and run.tx["gps"][1] == []
        assert run.truth == {"x": [(1001, {"a": 1}), (1006, [2])]}
        assert len(run.mag) == 0

def test_decoders_reproduce_the_decoded_channels_from_raw_bytes(table_run: Path) -> None:
    run = adsim.read_run(table_run)
    mag = adsim.Hmr2300Decoder()
    counts = [mag.feed(chunk)["counts"] for chunk in run.raw["mag"][1]]
    counts.append(mag.finish()["counts"])
    assert np.array_equal(np.concatenate(counts), run.mag.counts)
    assert mag.format == "ascii"
    assert mag.stats["frames"] == len(run.mag)
    imu = adsim.Imu400Decoder()
    force = [imu.feed(chunk)["specific_force_mps2"] for chunk in run.raw["imu"][1]]
    assert np.array_equal(np.concatenate(force), run.imu.specific_force_mps2)
    gps = adsim.Z12Decoder()
    # the tracker emits each fix at the sentence that ends its epoch's cycle (learned from the
    # stream) and the recorder closes the last epoch, so nothing is left for finish()
    fixes = [f for chunk in run.raw["gps"][1] for f in gps.feed(chunk)["fixes"]]
    assert len(fixes) == len(run.gps)
    assert np.array_equal([f["lat_deg"] for f in fixes], run.gps.lat_deg)
    assert np.array_equal([f["usable"] for f in fixes], run.gps.usable)
    assert len(gps.finish()["fixes"]) == 0


def _hmr_ascii(counts: tuple[int, int, int]) -> bytes:
    """One HMR2300 ASCII line (the unit's layout: sign, two digits, comma, three digits)."""
    fields = []
    for v in counts:
        digits = f"{abs(v):5d}"
        fields.append(("-" if v < 0 else " ") + digits[:2] + "," + digits[2:])
    return ("  ".join(fields) + "  \r").encode()


def test_hmr2300_lines_that_jump_beyond_a_real_field_are_implausible() -> None:
    # A slow turn, and one line with its X thousands digit changed 2 -> 4 by the link.
    lines = [_hmr_ascii((2900 + 5 * k, 600 - 3 * k, 2500)) for k in range(10)]
    assert lines[5][2:3] == b"2"
    lines[5] = lines[5][:2] + b"4" + lines[5][3:]
    stream = b"".join(lines)
    # 2000 counts in one period: beyond one period at 50/s (1000), not at 10/s (5000).
    told = adsim.Hmr2300Decoder(rate_sps=50).feed(stream)
    assert len(told["counts"]) == 9
    assert [k for k, _ in told["errors"]] == ["implausible"]
    assert "jumps from 2920 to 4925" in told["errors"][0][1]
    assert len(adsim.Hmr2300Decoder().feed(stream)["counts"]) == 10
    for bad in [-1, 0, 70000, 10**30, "50", 50.0, True]:
        with pytest.raises(ValueError, match="rate_sps"):
            adsim.Hmr2300Decoder(rate_sps=bad)  # type: ignore[arg-type]


def test_decoders_report_bad_bytes_as_items_and_cut_anywhere(table_run: Path) -> None:
    stream = b"".join(adsim.read_run(table_run).raw["mag"][1])[:400]
    data = stream[:150] + b"\x00\xffgarbage\xfe" + stream[150:]
    whole = adsim.Hmr2300Decoder().feed(data)
    clean = adsim.Hmr2300Decoder().feed(stream)
    assert whole["errors"], "garbage must be reported"
    kind, message = whole["errors"][0]
    assert kind in {"framing", "length", "range", "checksum"} and message
    # at most the frame the garbage landed in is lost
    assert len(clean["counts"]) - 1 <= len(whole["counts"]) <= len(clean["counts"])
    one_by_one = adsim.Hmr2300Decoder()
    parts = [one_by_one.feed(data[i : i + 1]) for i in range(len(data))]
    assert np.array_equal(np.concatenate([p["counts"] for p in parts]), whole["counts"])
    assert sum(len(p["errors"]) for p in parts) == len(whole["errors"])
    assert one_by_one.stats["bytes_in"] == len(data)
    with pytest.raises(TypeError, match="bytes"):
        adsim.Hmr2300Decoder().feed("text")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="mode"):
        adsim.Imu400Decoder(mode="raw")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="pdop_limit"):
        adsim.Z12Decoder(pdop_limit=-1.0)
    imu = adsim.Imu400Decoder()
    junk = imu.feed(bytearray(range(256)) * 2)
    assert junk["rate_raw"].shape == (0, 3)
    # a run of garbage is one error item, reported when it ends (here: at the end of input)
    assert junk["errors"] + imu.finish()["errors"]
    assert imu.stats["frames"] == 0


def test_attitude_matches_the_cli(adsim_cli: Path, table_run: Path, tmp_path: Path) -> None:
    samples, reference = adsim.calibration_data(table_run)
    assert samples.shape == (len(reference), 3)
    cal = adsim.calibrate(samples, reference)
    truth = adsim.read_run(table_run).truth["calibration"][0][1]["magnetometer"]
    # 40 s of table data: the bias to within a few tens of nT of the simulator's truth
    assert np.all(np.abs(cal.bias - truth["bias"]) < 5 * cal.bias_std + 50.0)
    cal_path = tmp_path / "cal.json"
    adsim.save_calibration(cal_path, magnetometer=cal)
    out = tmp_path / "attitude.csv"
    run_cli(adsim_cli, "attitude", table_run, "--cal", cal_path, "-o", out)
    with out.open() as f:
        rows = list(csv.DictReader(f))
    result = adsim.attitude(adsim.read_run(table_run), cal_path)
    assert len(result) == len(rows) > 100
    assert np.array_equal(result.epochs.log_time_ns, [int(r["t_ns"]) for r in rows])
    assert np.array_equal(result.uncalibrated.log_time_ns, result.epochs.log_time_ns)
    for prefix, solution in [("", result.uncalibrated), ("cal_", result.calibrated)]:
        assert solution is not None
        cli = np.array([[float(r[f"{prefix}{a}_deg"]) for a in ("roll", "pitch", "heading")] for r in rows])
        cli_std = np.array([[float(r[f"{prefix}{a}_std_deg"]) for a in ("roll", "pitch", "heading")] for r in rows])
        assert np.max(np.abs(solution.euler_deg - cli)) <= CSV_DEG
        assert np.max(np.abs(solution.euler_std_deg - cli_std)) <= CSV_DEG
        assert np.all(solution.valid)
        # the quaternion and the Euler angles agree with adsim.euler
        assert np.allclose(adsim.euler(solution.q, degrees=True), solution.euler_deg, atol=1e-9)
    # a Calibration object works as the calibration argument too
    same = adsim.attitude(table_run, cal)
    assert same.calibrated is not None and result.calibrated is not None
    assert np.array_equal(same.calibrated.q, result.calibrated.q)
    without = adsim.attitude(table_run)
    assert without.calibrated is None
    assert np.array_equal(without.uncalibrated.q, result.uncalibrated.q)


def test_truncated_run_reads_up_to_the_cut(table_run: Path, tmp_path: Path) -> None:
    full = adsim.read_run(table_run)
    data = table_run.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    run = adsim.read_run(cut)
    assert run.truncated is not None and "cut.mcap" in run.truncated
    assert 0 < len(run.mag) < len(full.mag)
    n = len(run.mag)
    assert np.array_equal(run.mag.log_time_ns, full.mag.log_time_ns[:n])
    assert np.array_equal(run.mag.field_nt, full.mag.field_nt[:n])
    header_only = tmp_path / "header.mcap"
    header_only.write_bytes(data[:20])
    assert len(adsim.read_run(header_only).mag) == 0


def test_run_file_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        adsim.read_run(tmp_path / "missing.mcap")
    foreign = tmp_path / "notes.mcap"
    foreign.write_text("not an MCAP file")
    with pytest.raises(adsim.RunFileError, match="not an MCAP"):
        adsim.read_run(foreign)
    with pytest.raises(OSError):
        adsim.read_run(tmp_path)
    with pytest.raises(FileNotFoundError):
        adsim.attitude(tmp_path / "missing.mcap")
    with pytest.raises(TypeError):
        adsim.attitude(42)  # type: ignore[arg-type]


def test_example_plot_attitude_runs_and_writes_a_png(adsim_cli: Path, tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    import subprocess
    import sys

    from conftest import REPO

    run = tmp_path / "street.mcap"
    # the whole 630 s street path: the two 180° turns are what makes the horizontal bias seen;
    # seed 0 has the paper's calibration as its truth, which the Figure 6 bound below is about
    # (other seeds draw theirs from the datasheet spreads: raw errors can reach 20°)
    run_cli(adsim_cli, "simulate", "--scenario", "street", "--seed", "0", "-o", run)
    png = tmp_path / "attitude.png"
    done = subprocess.run([sys.executable, str(REPO / "examples" / "plot_attitude.py"), str(run), "-o", str(png)],
                          capture_output=True, text=True, check=False)
    assert done.returncode == 0, done.stderr
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the paper's Figure 6: raw minus calibrated within +-10 degrees
    for line in done.stdout.splitlines():
        if line.startswith("raw - calibrated"):
            low, high = (float(v) for v in line.split(":")[1].replace("deg", "").split(".."))
            assert -10.0 < low <= high < 10.0, line


def test_decoders_survive_random_bytes() -> None:
    rng = np.random.default_rng(123)
    data = rng.integers(0, 256, size=200_000, dtype=np.uint8).tobytes()
    # sprinkle frame starts and line ends so the decoders get past their first state
    data = data.replace(b"\x00", b"\xff").replace(b"\x01", b"\r").replace(b"\x02", b"$")
    for decoder in [adsim.Hmr2300Decoder(), adsim.Imu400Decoder(), adsim.Z12Decoder()]:
        out = decoder.feed(data)
        out_end = decoder.finish()
        stats = decoder.stats
        assert stats["bytes_in"] == len(data)
        assert sum(stats["errors"].values()) >= 1
        assert isinstance(out["errors"], list) and isinstance(out_end["errors"], list)
