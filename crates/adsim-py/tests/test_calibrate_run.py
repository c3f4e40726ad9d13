"""adsim.calibrate_run: the run calibration of `adsim calibrate RUN.mcap`, from Python."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

import adsim
from conftest import REPO, run_cli

STREET = REPO / "data" / "sample-street.mcap"


def test_street_run_equals_the_cli_file(adsim_cli: Path, tmp_path: Path) -> None:
    cli_json = tmp_path / "cli.json"
    run_cli(adsim_cli, "calibrate", STREET, "--format", "json", "-o", cli_json)
    calibration, notes = adsim.calibrate_run(STREET)
    assert json.loads(calibration.to_json()) == json.loads(cli_json.read_text())
    # the same numbers, to the last bit, through a Run as through a path
    from_run, notes_from_run = adsim.calibrate_run(adsim.read_run(STREET))
    assert from_run.to_json() == calibration.to_json()
    assert notes_from_run == notes
    # a level road: the accelerometer's horizontal bias comes from the dot product, and the
    # CLI prints the same notes
    assert any(n.startswith("accelerometer: level-only data") for n in notes), notes
    text = run_cli(adsim_cli, "calibrate", STREET)
    for n in notes:
        assert f"note: {n.split(': ', 1)[1]}" in text


def test_table_run_equals_the_cli_file(adsim_cli: Path, table_run: Path, tmp_path: Path) -> None:
    cli_json = tmp_path / "cli.json"
    run_cli(adsim_cli, "calibrate", table_run, "--format", "json", "-o", cli_json)
    calibration, notes = adsim.calibrate_run(table_run)
    assert json.loads(calibration.to_json()) == json.loads(cli_json.read_text())
    assert calibration.magnetometer is not None
    # tilted poses: no level-only fallback
    assert not any("level-only" in n for n in notes), notes
    # a sensor the run cannot calibrate comes back as a note with the CLI's reason
    text = run_cli(adsim_cli, "calibrate", table_run)
    if calibration.accelerometer is None:
        reasons = [n for n in notes if n.startswith("accelerometer: not calibrated: ")]
        assert len(reasons) == 1, notes
        assert f"Accelerometer: not calibrated: {reasons[0].split(': ', 2)[2]}" in text
    else:
        assert "Accelerometer: not calibrated" not in text


def test_bad_inputs_raise_typed_errors(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError):
        adsim.calibrate_run(tmp_path / "missing.mcap")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"not an mcap file")
    with pytest.raises(adsim.RunFileError):
        adsim.calibrate_run(junk)
    with pytest.raises(ValueError):
        adsim.calibrate_run(STREET, mag_noise_nt=-1.0)
    with pytest.raises(TypeError):
        adsim.calibrate_run(3.5)  # type: ignore[arg-type]
