"""adsim.igrf against the project's IGRF-14 reference rows and against ppigrf; adsim.gravity
against the WGS-84 closed form."""

from __future__ import annotations

import csv
import datetime as dt
from pathlib import Path

import numpy as np
import pytest

import adsim

DATA = Path(__file__).parent / "data"
# igrf_sample.csv: pyIGRF columns use the decimal-year time convention, as adsim does; they
# differ from an exact evaluation by at most 0.011 nT (pyIGRF's rounded b^2), docs/geomag.md.
PYIGRF_TOL_NT = 0.02
# ppigrf interpolates in elapsed time instead of decimal years: up to 0.26 nT apart.
PPIGRF_TOL_NT = 0.3
# WGS-84 normal gravity, two implementations of the same closed form: rounding only.
GRAVITY_TOL_MPS2 = 1e-9


def sample_rows():
    with open(DATA / "igrf_sample.csv", newline="") as f:
        return list(csv.DictReader(f))


def test_igrf_matches_reference_rows() -> None:
    rows = sample_rows()
    assert len(rows) == 10
    lat = np.array([float(r["lat_geodetic_deg"]) for r in rows])
    lon = np.array([float(r["lon_deg"]) for r in rows])
    height_m = np.array([float(r["height_km"]) * 1000.0 for r in rows])
    year = np.array([float(r["decimal_year"]) for r in rows])
    expected = np.array([[float(r[f"pyigrf_{c}_nT"]) for c in "NED"] for r in rows])
    field = adsim.igrf(lat, lon, height_m, year)
    assert field.shape == (10, 3)
    assert np.max(np.abs(field - expected)) < PYIGRF_TOL_NT
    # the same instants as datetime64 give the same decimal years, hence the same field
    times = np.array([r["datetime_utc"] for r in rows], dtype="datetime64[s]")
    assert np.max(np.abs(adsim.igrf(lat, lon, height_m, times) - field)) < 1e-6


def test_igrf_matches_ppigrf() -> None:
    ppigrf = pytest.importorskip("ppigrf")
    rng = np.random.default_rng(14)
    n = 12
    lat = rng.uniform(-89.0, 89.0, n)
    lon = rng.uniform(-180.0, 180.0, n)
    height_m = rng.uniform(0.0, 2000.0, n)
    when = [dt.datetime(1950, 1, 1) + dt.timedelta(days=float(d)) for d in rng.uniform(0, 29000, n)]
    field = adsim.igrf(lat, lon, height_m, np.array(when, dtype="datetime64[us]"))
    for i in range(n):
        be, bn, bu = ppigrf.igrf(lon[i], lat[i], height_m[i] / 1000.0, when[i])
        expected = np.array([np.ravel(bn)[0], np.ravel(be)[0], -np.ravel(bu)[0]])
        assert np.max(np.abs(field[i] - expected)) < PPIGRF_TOL_NT, (i, field[i], expected)


def test_igrf_time_forms_agree() -> None:
    site = (-23.20845, -45.86138, 609.2)
    naive = dt.datetime(2011, 6, 1)
    aware = dt.datetime(2011, 6, 1, 3, tzinfo=dt.timezone(dt.timedelta(hours=3)))
    ref = adsim.igrf(*site, 2011.413698630)
    assert ref.shape == (3,)
    for t in [naive, aware, np.datetime64("2011-06-01T00:00:00"), "2011-06-01T00:00:00Z", [naive]]:
        got = adsim.igrf(*site, t)
        assert np.allclose(np.reshape(got, 3), ref, atol=1e-6), t


def test_igrf_broadcasts_scalars_against_arrays() -> None:
    years = np.linspace(2010.0, 2012.0, 5)
    field = adsim.igrf(-23.2, -45.9, 600.0, years)
    assert field.shape == (5, 3)
    for i, y in enumerate(years):
        assert np.allclose(field[i], adsim.igrf(-23.2, -45.9, 600.0, y))


def test_igrf_errors() -> None:
    with pytest.raises(adsim.GeomagError, match=r"igrf\[1\]"):
        adsim.igrf([0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [2000.0, 1800.0])
    with pytest.raises(ValueError):
        adsim.igrf(91.0, 0.0, 0.0, 2000.0)
    with pytest.raises(ValueError):
        adsim.igrf(np.nan, 0.0, 0.0, 2000.0)
    with pytest.raises(ValueError, match="does not match"):
        adsim.igrf([0.0, 1.0], [0.0, 1.0, 2.0], 0.0, 2000.0)
    with pytest.raises(ValueError, match="NaT"):
        adsim.igrf(0.0, 0.0, 0.0, np.array(["NaT"], dtype="datetime64[ns]"))
    with pytest.raises(ValueError, match="cannot parse"):
        adsim.igrf(0.0, 0.0, 0.0, "not a date")
    with pytest.raises(TypeError):
        adsim.igrf(0.0, 0.0, 0.0, object())
    with pytest.raises(TypeError):
        adsim.igrf(0.0j, 0.0, 0.0, 2000.0)


def somigliana_mps2(lat_deg: np.ndarray, height_m: np.ndarray) -> np.ndarray:
    # WGS-84 (NIMA TR8350.2 eqs. 4-1 and 4-3)
    a, f = 6378137.0, 1 / 298.257223563
    gamma_e, k, e2 = 9.7803253359, 0.00193185265241, 6.69437999013e-3
    m = 0.00344978650684
    s2 = np.sin(np.radians(lat_deg)) ** 2
    gamma0 = gamma_e * (1 + k * s2) / np.sqrt(1 - e2 * s2)
    return gamma0 * (1 - 2 / a * (1 + f + m - 2 * f * s2) * height_m + 3 / a**2 * height_m**2)


def test_gravity_matches_wgs84_closed_form() -> None:
    lat = np.linspace(-90.0, 90.0, 37)
    height = np.linspace(0.0, 3000.0, 37)
    g = adsim.gravity(lat, height)
    assert g.shape == (37,)
    assert np.max(np.abs(g - somigliana_mps2(lat, height))) < GRAVITY_TOL_MPS2
    assert isinstance(adsim.gravity(0.0, 0.0), float)
    assert abs(adsim.gravity(0.0, 0.0) - 9.7803253359) < 1e-9
    with pytest.raises(ValueError):
        adsim.gravity(100.0, 0.0)
