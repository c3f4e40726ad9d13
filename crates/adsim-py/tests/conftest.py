"""Shared fixtures: the adsim CLI (to make simulated runs and to compare with its output)."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[3]


def find_cli() -> Path | None:
    """ADSIM_BIN, else the CLI built in CARGO_TARGET_DIR or target/, else `adsim` on PATH."""
    if "ADSIM_BIN" in os.environ:
        return Path(os.environ["ADSIM_BIN"])
    target = Path(os.environ.get("CARGO_TARGET_DIR", REPO / "target"))
    for profile in ["release", "opt-test", "debug"]:
        candidate = target / profile / "adsim"
        if candidate.is_file():
            return candidate
    found = shutil.which("adsim")
    return Path(found) if found else None


@pytest.fixture(scope="session")
def adsim_cli() -> Path:
    cli = find_cli()
    if cli is None or not cli.is_file():
        if os.environ.get("CI"):
            pytest.fail("the adsim CLI is needed (set ADSIM_BIN or build it with cargo)")
        pytest.skip("the adsim CLI is not built (set ADSIM_BIN)")
    return cli


def run_cli(cli: Path, *args: str | os.PathLike[str]) -> str:
    done = subprocess.run([str(cli), *map(str, args)], capture_output=True, text=True, check=False)
    assert done.returncode == 0, f"adsim {' '.join(map(str, args))} failed:\n{done.stderr}"
    return done.stdout


@pytest.fixture(scope="session")
def table_run(adsim_cli: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 40 s simulated air-bearing-table run (tilted poses: every calibration parameter shows)."""
    path = tmp_path_factory.mktemp("runs") / "table.mcap"
    run_cli(adsim_cli, "simulate", "--scenario", "table", "--seed", "3", "--duration", "40", "-o", path)
    return path
