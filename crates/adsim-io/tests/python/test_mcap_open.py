"""A run written by adsim opens with the Python `mcap` package, and its messages validate.

The run comes from `ADSIM_SAMPLE_RUN` (set by scripts/test.d/20-mcap-python.sh) or is written
here with `cargo run --example write_sample_run -p adsim-io`. The published Foxglove schemas
to compare against come from `ADSIM_FOXGLOVE_REFERENCE_DIR` (the same script fetches
`@foxglove/schemas` with npm); with `ADSIM_REQUIRE_FOXGLOVE_REFERENCE=1` their absence fails.
"""

import base64
import json
import os
import subprocess
from pathlib import Path

import jsonschema
import pytest
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader

ROOT = Path(__file__).resolve().parents[4]
SCHEMA_DIR = ROOT / "crates" / "adsim-io" / "src" / "run" / "schemas"
FOXGLOVE = ["foxglove.LocationFix", "foxglove.FrameTransform", "foxglove.Log"]
EXPECTED_TOPICS = {
    "/mag/raw", "/imu/raw", "/gps/raw", "/mag/tx", "/mag", "/imu", "/gps/fix", "/gps/location",
    "/attitude/uncalibrated", "/attitude/calibrated", "/tf", "/log", "/truth/attitude",
}


@pytest.fixture(scope="module")
def sample_run(tmp_path_factory) -> Path:
    given = os.environ.get("ADSIM_SAMPLE_RUN")
    if given:
        return Path(given)
    out = tmp_path_factory.mktemp("run") / "sample.mcap"
    subprocess.run(
        ["cargo", "run", "-q", "--profile", "opt-test", "--example", "write_sample_run",
         "-p", "adsim-io", "--", str(out)],
        cwd=ROOT, check=True,
    )
    return out


def read_all(path: Path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        messages = [(s, c, m) for s, c, m in reader.iter_messages()]
    return summary, messages


def test_summary_and_topics(sample_run):
    summary, messages = read_all(sample_run)
    assert summary is not None, "a finished run has a summary"
    assert summary.statistics.message_count == len(messages) > 0
    topics = {c.topic for c in summary.channels.values()}
    assert topics == EXPECTED_TOPICS
    for _, channel, _ in messages:
        assert channel.message_encoding == "json"
    names = {s.name for s in summary.schemas.values()}
    assert set(FOXGLOVE) <= names
    assert all(s.encoding == "jsonschema" for s in summary.schemas.values())
    times = [m.log_time for _, _, m in messages]
    assert times == sorted(times)


def test_every_message_validates_against_its_schema(sample_run):
    _, messages = read_all(sample_run)
    validators = {}
    seen = set()
    for schema, channel, message in messages:
        if schema.id not in validators:
            s = json.loads(schema.data)
            jsonschema.Draft202012Validator.check_schema(s)
            validators[schema.id] = jsonschema.Draft202012Validator(s)
        payload = json.loads(message.data)
        validators[schema.id].validate(payload)
        seen.add(schema.name)
    assert set(FOXGLOVE) <= seen, "every Foxglove schema has messages in the sample"


def test_foxglove_specifics(sample_run):
    _, messages = read_all(sample_run)
    by_topic = {}
    for _, c, m in messages:
        by_topic.setdefault(c.topic, []).append((m, json.loads(m.data)))
    for _, loc in by_topic["/gps/location"]:
        assert len(loc["position_covariance"]) == 9
        assert set(loc["timestamp"]) == {"sec", "nsec"}
    frames = {(t["parent_frame_id"], t["child_frame_id"]) for _, t in by_topic["/tf"]}
    assert frames == {("world", "ned"), ("ned", "body")}
    # The first /tf is the static world -> ned, at the run's first log time.
    first_tf = by_topic["/tf"][0][1]
    assert (first_tf["parent_frame_id"], first_tf["child_frame_id"]) == ("world", "ned")
    assert by_topic["/tf"][0][0].log_time == min(m.log_time for _, _, m in messages)
    # ned -> body carries the calibrated attitude quaternion in x, y, z, w order.
    att = [a for _, a in by_topic["/attitude/calibrated"]]
    body = [t for _, t in by_topic["/tf"] if t["child_frame_id"] == "body"]
    assert len(att) == len(body)
    for a, t in zip(att, body):
        w, x, y, z = a["quaternion_wxyz"]
        assert t["rotation"] == {"x": x, "y": y, "z": z, "w": w}
    for m, log in by_topic["/log"]:
        ts = log["timestamp"]
        assert ts["sec"] * 10**9 + ts["nsec"] == m.log_time


def test_raw_bytes_are_lossless(sample_run):
    _, messages = read_all(sample_run)
    raw = [json.loads(m.data) for _, c, m in messages if c.topic == "/mag/raw"]
    for i, r in enumerate(raw):
        data = base64.b64decode(r["data"], validate=True)
        assert data == bytes((i * 28 + k) % 256 for k in range(28))


def test_metadata_and_attachments(sample_run):
    with open(sample_run, "rb") as f:
        reader = make_reader(f)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        atts = {a.name: a for a in reader.iter_attachments()}
    assert meta["device.mag"]["baud"] == "19200"
    assert atts["config.json"].media_type == "application/json"
    assert json.loads(atts["config.json"].data)["mag"]["rate_hz"] == 50


def test_a_cut_run_reads_linearly_up_to_the_cut(sample_run, tmp_path):
    data = sample_run.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 6 // 10])
    got = 0
    with open(cut, "rb") as f, pytest.raises((McapError, EOFError, ValueError)):
        for _ in NonSeekingReader(f).iter_messages(log_time_order=False):
            got += 1
    assert got > 100, "flushes once a second: most of the first 60 % is readable"


def test_foxglove_schema_files_match_the_published_ones(sample_run):
    summary, _ = read_all(sample_run)
    stored = {s.name: json.loads(s.data) for s in summary.schemas.values()}
    ref_dir = os.environ.get("ADSIM_FOXGLOVE_REFERENCE_DIR")
    for name in FOXGLOVE:
        ours = json.loads((SCHEMA_DIR / f"{name}.json").read_text())
        assert stored[name] == ours, f"{name}: the file stores the crate's schema"
        assert ours["title"] == name
    if not ref_dir:
        if os.environ.get("ADSIM_REQUIRE_FOXGLOVE_REFERENCE") == "1":
            pytest.fail("ADSIM_FOXGLOVE_REFERENCE_DIR is not set")
        pytest.skip("no published Foxglove schemas to compare with (set ADSIM_FOXGLOVE_REFERENCE_DIR)")
    for name in FOXGLOVE:
        published = json.loads((Path(ref_dir) / f"{name}.json").read_text())
        ours = json.loads((SCHEMA_DIR / f"{name}.json").read_text())
        assert ours == published, f"{name} differs from @foxglove/schemas"
