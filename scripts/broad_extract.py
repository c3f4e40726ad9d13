#!/usr/bin/env python3
"""Extract the compact BROAD subset that adsim's tests read (tests/data/broad/).

Reads the three undisturbed BROAD trials (MAT 5 files, github.com/dlaidig/broad at commit
7e2f8189bb4a3ac91eae32c69b6bc87f08a6e2ad, folder data_mat/; CC BY 4.0; Laidig et al., Data
6(7):72, 2021, doi:10.3390/data6070072) and writes, per trial, every K-th sample as a
little-endian f64 table (format below). Run from the repository root:

    python scripts/broad_extract.py SOURCE_DIR          # SOURCE_DIR holds the .mat files

Reduction: plain decimation (rows 0, K, 2K, ... of the original 285.714 Hz stream), no filtering
and no averaging, so every row is one original sample with its original noise; opt_quat rows
that are NaN (optical system lost the body) are kept as NaN. Units are converted only where the
project's conventions require it: magnetic field µT → nT (× 1000). Nothing else is changed (the
sensor frame stays BROAD's IMU frame, the quaternion stays IMU-w.r.t.-ENU; the tests convert).

File format (`<trial>.f64`), all little-endian:

    offset  type     content
    0       8 bytes  magic b"BROADF64"
    8       u32      format version (1)
    12      u32      number of columns C (15)
    16      u64      number of rows N
    24      u32      decimation factor K
    28      u32      reserved (0)
    32      f64      original sampling rate (Hz)
    40      N×C f64  rows, row-major, columns:
            t_s, acc_x, acc_y, acc_z (m/s²), mag_x, mag_y, mag_z (nT),
            gyr_x, gyr_y, gyr_z (rad/s), opt_w, opt_x, opt_y, opt_z, movement (0 or 1)

t_s is the original sample index divided by the original sampling rate.
"""

import hashlib
import pathlib
import struct
import sys

import numpy as np
import scipy.io

# sha256 of the source files (from the source README), so a changed input is noticed.
TRIALS = {
    "02_undisturbed_slow_rotation_B": "2ab69f86aab5fcc018399068baaabc725bb4b53862aefbef70eaf0256da1930a",
    "07_undisturbed_fast_rotation_B": "bc1ed36ec3f8d279a3b81078d229549fd4c55ed8338e42c3bd83ab89146096b5",
    "15_undisturbed_fast_translation_A": "4290740d09dc3e055dd3cc939d083fa55321a9c90c0cb0aa3a6ffc26c4350951",
}
# Every 10th sample: 28.6 Hz, about 5 300 rows and 0.63 MB per trial, 1.9 MB for the three.
DECIMATION = 10
MAGIC = b"BROADF64"
VERSION = 1
COLUMNS = 15
UT_TO_NT = 1000.0


def extract(src: pathlib.Path, name: str, sha256: str, out_dir: pathlib.Path) -> str:
    path = src / f"{name}.mat"
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != sha256:
        raise SystemExit(f"{path}: sha256 {digest}, expected {sha256} (not the BROAD commit cited)")
    d = scipy.io.loadmat(path)
    fs = float(d["sampling_rate"].ravel()[0])
    n = d["imu_acc"].shape[0]
    for key, width in (("imu_acc", 3), ("imu_mag", 3), ("imu_gyr", 3), ("opt_quat", 4)):
        if d[key].shape != (n, width):
            raise SystemExit(f"{path}: {key} has shape {d[key].shape}, expected ({n}, {width})")
    idx = np.arange(0, n, DECIMATION)
    table = np.column_stack(
        [
            idx / fs,
            d["imu_acc"][idx],
            d["imu_mag"][idx] * UT_TO_NT,
            d["imu_gyr"][idx],
            d["opt_quat"][idx],
            d["movement"].ravel()[idx].astype(np.float64),
        ]
    ).astype("<f8")
    assert table.shape == (len(idx), COLUMNS)
    header = MAGIC + struct.pack("<IIQII d", VERSION, COLUMNS, len(idx), DECIMATION, 0, fs)
    assert len(header) == 40
    out = out_dir / f"{name}.f64"
    out.write_bytes(header + table.tobytes())
    nan_rows = int(np.isnan(table[:, 10]).sum())
    return (
        f"| {name} | {n} | {len(idx)} | {fs * 1.0 / DECIMATION:.3f} | {int(table[:, 14].sum())} "
        f"| {nan_rows} | {out.stat().st_size} |"
    )


def main() -> None:
    if len(sys.argv) != 2:
        raise SystemExit("usage: broad_extract.py SOURCE_DIR (the folder with the BROAD .mat files)")
    src = pathlib.Path(sys.argv[1])
    out_dir = pathlib.Path(__file__).resolve().parent.parent / "tests" / "data" / "broad"
    out_dir.mkdir(parents=True, exist_ok=True)
    print("| trial | original rows | rows | rate (Hz) | movement rows | NaN opt_quat rows | bytes |")
    print("|---|---|---|---|---|---|---|")
    for name, sha in TRIALS.items():
        print(extract(src, name, sha, out_dir))


if __name__ == "__main__":
    main()
