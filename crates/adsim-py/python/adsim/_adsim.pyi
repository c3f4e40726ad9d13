"""adsim's extension module: attitude, reference models, calibration, device decoders, run files.

Conventions everywhere: NED reference frame, FRD body frame; quaternions are Hamilton,
scalar first (w, x, y, z), unit norm, w >= 0, and describe ``ned_from_body``
(v_ned = R(q) v_body); Euler angles are aerospace 3-2-1 (roll, pitch, heading) with
R(q) = Rz(heading) Ry(pitch) Rx(roll). Units: nT, m/s^2, rad/s, rad (degrees only where a name
ends in ``_deg`` or ``degrees=True``), positions in degrees and metres (WGS-84 ellipsoidal
height), times in ns since the Unix epoch (UTC).

Array arguments accept anything numpy converts to a real array; C-contiguous float64 arrays
are used without a copy. A wrong shape raises ``ValueError``, a non-real dtype ``TypeError``.
"""

import datetime
import os
import pathlib
from typing import Any, Literal, Mapping, Optional, Sequence, Union, final

import numpy as np
import numpy.typing as npt

__all__ = [
    "__version__",
    "build_profile",
    "AdsimError",
    "AttitudeError",
    "GeomagError",
    "CalibrationError",
    "DecodeError",
    "RunFileError",
    "QuestResult",
    "quest",
    "euler",
    "quaternion_from_euler",
    "euler_covariance",
    "attitude_error",
    "igrf",
    "gravity",
    "Calibration",
    "CalibrationFile",
    "calibrate",
    "load_calibration",
    "save_calibration",
    "Hmr2300Decoder",
    "Imu400Decoder",
    "Z12Decoder",
    "Channel",
    "Run",
    "read_run",
    "RunAttitude",
    "attitude",
    "info",
    "calibrate_run",
    "calibration_data",
    "Track",
    "track",
    "Emulator",
    "LiveAttitude",
    "LiveEpoch",
    "LiveSession",
    "live",
]

__version__: str
build_profile: str

_Float = npt.NDArray[np.float64]
_Path = Union[str, "os.PathLike[str]"]
_ArrayLike = npt.ArrayLike
_Time = Union[
    float,
    str,
    datetime.date,
    np.datetime64,
    npt.NDArray[Any],
    Sequence[Union[float, str, datetime.date, np.datetime64]],
]

# --- exceptions -------------------------------------------------------------------------------

class AdsimError(Exception):
    """Base class of the exceptions raised by adsim."""

class AttitudeError(AdsimError, ValueError):
    """An attitude problem without a solution: too few or parallel observations, zero or
    non-finite vectors, non-positive weights or sigmas."""

class GeomagError(AdsimError, ValueError):
    """A position or time outside the IGRF-14 / WGS-84 models (e.g. a date outside 1900-2030, a
    latitude beyond +-90 deg, a non-finite input)."""

class CalibrationError(AdsimError, ValueError):
    """The calibration solver failed (too few or degenerate samples, no convergence), or a
    calibration file is malformed."""

class DecodeError(AdsimError, ValueError):
    """Bytes that do not follow the device protocol."""

class RunFileError(AdsimError, ValueError):
    """A file that is not a readable adsim MCAP run."""

# --- attitude ---------------------------------------------------------------------------------

@final
class QuestResult:
    """The QUEST solution of every epoch (see :func:`quest`).

    For an unbatched problem ((k, 3) input) the leading N axis is absent.
    """

    @property
    def q(self) -> _Float:
        """(N, 4) float64: w, x, y, z of ``ned_from_body``, w >= 0."""
    @property
    def loss(self) -> _Float:
        """(N,) float64: Wahba's loss at the solution, in the units of the weights."""
    @property
    def covariance(self) -> _Float:
        """(N, 3, 3) float64: covariance of the body-frame attitude error angle, rad^2."""
    @property
    def lambda_max(self) -> _Float:
        """(N,) float64: largest eigenvalue of Davenport's K matrix."""
    @property
    def iterations(self) -> npt.NDArray[np.uint32]:
        """(N,) uint32: Newton iterations on the characteristic equation."""

def quest(
    body: _ArrayLike,
    reference: _ArrayLike,
    weights: Optional[_ArrayLike] = None,
    sigma: Optional[_ArrayLike] = None,
    *,
    threads: Optional[int] = None,
) -> QuestResult:
    """Solve Wahba's problem with QUEST, for every epoch, with the attitude covariance.

    Parameters
    ----------
    body : array_like, shape (N, k, 3) or (k, 3)
        k >= 2 observed directions per epoch in the body frame (any length: normalised inside;
        e.g. magnetometer in nT and accelerometer in m/s^2).
    reference : array_like, shape (N, k, 3) or (k, 3)
        The same k directions in NED (e.g. the IGRF field and (0, 0, -g)). A (k, 3) array is
        shared by every epoch.
    weights : array_like, shape (), (k,) or (N, k), optional
        Positive QUEST weights a_i (they need not sum to 1). Default: sigma**-2 (the optimal
        weights) when ``sigma`` is given, else 1.
    sigma : array_like, shape (), (k,) or (N, k), optional
        Angular standard deviation of each observation, rad (Shuster's measurement model).
        Default: weights**-0.5, i.e. the weights are taken as inverse variances in rad^-2.
        The covariance is the general one, valid for any weights:
        P = F^-1 (sum a_i^2 sigma_i^2 (I - b_i b_i^T)) F^-1, F = sum a_i (I - b_i b_i^T).
    threads : int, optional
        OS threads for large batches (default: one per core; each thread takes a block of at
        least 4096 epochs, so small batches use one). The GIL is released either way; the
        results do not depend on it.

    Returns
    -------
    QuestResult
        ``q`` (N, 4), ``loss`` (N,), ``covariance`` (N, 3, 3) rad^2, ``lambda_max`` (N,),
        ``iterations`` (N,).

    Raises
    ------
    ValueError
        Wrong shapes.
    TypeError
        Non-real dtypes.
    AttitudeError
        An epoch without a solution (fewer than 2 observations, zero or non-finite vectors,
        all vectors parallel, non-positive weights or sigmas); the message names the epoch.
    """

def euler(q: _ArrayLike, degrees: bool = False) -> _Float:
    """Euler angles (aerospace 3-2-1) of ``ned_from_body`` quaternions.

    Parameters
    ----------
    q : array_like, shape (N, 4) or (4,)
        w, x, y, z (normalised inside).
    degrees : bool
        Angles in degrees instead of radians.

    Returns
    -------
    ndarray, float64, shape (N, 3) or (3,)
        Roll in (-180, 180], pitch in [-90, 90], heading in [0, 360) clockwise from true north.

    Raises
    ------
    ValueError
        Wrong shape, or a zero or non-finite quaternion.
    """

def quaternion_from_euler(angles: _ArrayLike, degrees: bool = False) -> _Float:
    """Quaternions from Euler angles (aerospace 3-2-1).

    Parameters
    ----------
    angles : array_like, shape (N, 3) or (3,)
        Roll, pitch, heading.
    degrees : bool
        Angles in degrees instead of radians.

    Returns
    -------
    ndarray, float64, shape (N, 4) or (4,)
        w, x, y, z of ``ned_from_body``, w >= 0.
    """

def euler_covariance(q: _ArrayLike, covariance: _ArrayLike) -> _Float:
    """Covariance of (roll, pitch, heading) from the attitude covariance.

    Parameters
    ----------
    q : array_like, shape (N, 4) or (4,)
        The attitudes (w, x, y, z, ``ned_from_body``).
    covariance : array_like, shape (N, 3, 3) or (3, 3)
        Covariance of the body-frame error angle, rad^2 (``QuestResult.covariance``).

    Returns
    -------
    ndarray, float64, shape (N, 3, 3) or (3, 3)
        Covariance of (roll, pitch, heading), rad^2 (first order).
    """

def attitude_error(q_true: _ArrayLike, q_est: _ArrayLike) -> _Float:
    """Body-frame error angle between two attitudes: ``q_true = q_est * dq(dtheta)``.

    Parameters
    ----------
    q_true, q_est : array_like, shape (N, 4) or (4,)
        w, x, y, z of ``ned_from_body``.

    Returns
    -------
    ndarray, float64, shape (N, 3) or (3,)
        The rotation vector dtheta, rad, in the body frame.
    """

# --- reference models -------------------------------------------------------------------------

def igrf(lat_deg: _ArrayLike, lon_deg: _ArrayLike, height_m: _ArrayLike, time: _Time) -> _Float:
    """The IGRF-14 main geomagnetic field in local geodetic NED.

    Each argument is a scalar or an array; all arrays must have the same shape (N,) (scalars
    are broadcast).

    Parameters
    ----------
    lat_deg : array_like
        Geodetic (WGS-84) latitude, degrees, in [-90, 90].
    lon_deg : array_like
        East longitude, degrees.
    height_m : array_like
        WGS-84 ellipsoidal height, m (GPS height, not above mean sea level).
    time : float, str, datetime, numpy.datetime64 or array of these
        Decimal years (2011.5), ISO 8601 strings, ``datetime``/``date`` objects (naive ones are
        UTC, aware ones are converted to UTC) or ``numpy.datetime64`` of any unit.
        IGRF-14 covers 1900-2030.

    Returns
    -------
    ndarray, float64, shape (N, 3) or (3,)
        North, east, down components, nT.

    Raises
    ------
    GeomagError
        A time or latitude outside the model, or a non-finite input; the message names the
        element.
    ValueError
        Shapes that do not broadcast, a NaT or an unparsable time string.
    TypeError
        Non-real arguments, or times of an unsupported type.
    """

def gravity(lat_deg: _ArrayLike, height_m: _ArrayLike) -> Any:
    """WGS-84 normal gravity (Somigliana, second-order height correction).

    Parameters
    ----------
    lat_deg : array_like
        Geodetic latitude, degrees.
    height_m : array_like
        Ellipsoidal height, m (valid near the surface).

    Returns
    -------
    float or ndarray, float64, shape (N,)
        The magnitude g, m/s^2; a float when both arguments are scalars. A level accelerometer
        at rest reads the specific force (0, 0, -g) in NED.

    Raises
    ------
    GeomagError
        A latitude outside [-90, 90] or a non-finite input.
    """

# --- calibration ------------------------------------------------------------------------------

@final
class Calibration:
    """One sensor's calibration, h = T^-1 S^-1 (m - o), in the sensor frame (before the
    sensor-to-body alignment). Model and parameters of docs/calibration.md s1.1.

    The array properties are in nT (magnetometer) or m/s^2 (accelerometer), whatever unit the
    calibration file uses (``unit``).
    """

    @property
    def sensor(self) -> Literal["mag", "accel"]:
        """Which sensor."""
    @property
    def model(self) -> str:
        """"full", "scale", "bias", "planar" or "horizontal"."""
    @property
    def unit(self) -> str:
        """The unit of the calibration file ("nT", "uT", "mG", "G", "m/s2", "g")."""
    @property
    def bias(self) -> _Float:
        """(3,) float64: bias o, nT or m/s^2."""
    @property
    def bias_std(self) -> _Float:
        """(3,) float64: standard deviation of the bias, nT or m/s^2."""
    @property
    def scale(self) -> _Float:
        """(3,) float64: scale factors (a, b, c)."""
    @property
    def scale_std(self) -> _Float:
        """(3,) float64: their standard deviations."""
    @property
    def misalignment(self) -> _Float:
        """(3,) float64: non-orthogonality angles (rho, phi, lambda), rad."""
    @property
    def misalignment_std(self) -> _Float:
        """(3,) float64: their standard deviations, rad."""
    @property
    def estimated(self) -> dict[str, npt.NDArray[np.bool_]]:
        """Which parameters were estimated (the others were held at nominal values):
        {"bias": (3,), "scale": (3,), "misalignment": (3,)} bool arrays."""
    @property
    def covariance(self) -> _Float:
        """(9, 9) float64: joint covariance in the order bias xyz (nT or m/s^2), scale xyz,
        rho phi lambda (rad), including the consider terms of held parameters."""
    @property
    def residual_before(self) -> dict[str, float]:
        """Radial residual |m| - H of the raw data: mean, std, max_abs (nT or m/s^2), samples."""
    @property
    def residual_after(self) -> dict[str, float]:
        """Radial residual |h| - H after calibration."""
    @property
    def reference_magnitude(self) -> float:
        """Mean reference magnitude sqrt(mean H^2), nT or m/s^2."""
    @property
    def samples(self) -> int:
        """Samples used."""
    @property
    def outliers(self) -> int:
        """Samples beyond 3 robust sigma at the solution."""
    @property
    def held_because(self) -> str:
        """Why parameters were held: "none", "not-in-model" or "not-supported"."""
    @property
    def unobservable(self) -> list[str]:
        """Parameter combinations the data could not determine."""
    def apply(self, samples: _ArrayLike) -> _Float:
        """Correct raw samples.

        Parameters
        ----------
        samples : array_like, shape (N, 3) or (3,)
            Raw measurements in the sensor frame, nT or m/s^2.

        Returns
        -------
        ndarray, float64, same shape
            h = T^-1 S^-1 (m - o).
        """
    def to_json(self) -> str:
        """This sensor's object of cal.json, as JSON text."""

@final
class CalibrationFile:
    """A cal.json: a magnetometer and/or an accelerometer calibration (either may be None)."""

    def __new__(
        cls,
        magnetometer: Optional[Calibration] = None,
        accelerometer: Optional[Calibration] = None,
    ) -> "CalibrationFile": ...
    @property
    def version(self) -> int:
        """Format version (1)."""
    @property
    def magnetometer(self) -> Optional[Calibration]:
        """The magnetometer's calibration."""
    @property
    def accelerometer(self) -> Optional[Calibration]:
        """The accelerometer's calibration."""
    def save(self, path: _Path) -> None:
        """Write the file (pretty JSON; every number reads back to the same float64)."""
    def to_json(self) -> str:
        """The file's JSON text."""

def calibrate(
    samples: _ArrayLike,
    reference: _ArrayLike,
    sigma: Optional[_ArrayLike] = None,
    model: Literal["auto", "full", "scale", "bias", "planar", "horizontal"] = "auto",
    sensor: Literal["mag", "accel"] = "mag",
    *,
    reference_sigma: Optional[float] = None,
    inclination_deg: Optional[float] = None,
    robust: bool = True,
    bias_prior_std: Optional[float] = None,
    scale_prior_std: Optional[float] = None,
    misalignment_prior_std: Optional[float] = None,
    support_ratio: Optional[float] = None,
    map_prior: bool = True,
    stability_blocks: int = 4,
) -> Calibration:
    """Attitude-independent ellipsoid calibration (Foster & Elkaim; maximum likelihood).

    Parameters
    ----------
    samples : array_like, shape (N, 3)
        Raw measurements, sensor frame: nT (magnetometer) or m/s^2 (accelerometer, static
        samples).
    reference : float or array_like, shape (N,)
        Reference magnitude H: |IGRF| (nT) or local gravity (m/s^2), one for all or one per
        sample.
    sigma : float or array_like, shape (N,), optional
        Per-axis noise of the samples (same unit). Default: estimated from the residuals.
    model : str
        "auto" picks the largest model the data determine (full, scale, planar, horizontal, bias) and holds
        the rest at nominal values, carrying their prior sigma into the covariance.
    sensor : str
        "mag" or "accel".
    reference_sigma : float, optional
        Shared uncertainty of the reference magnitude itself (e.g. 93 nT for IGRF versus the
        local field), carried into the covariance.
    inclination_deg : float, optional
        Inclination of the reference below the horizontal (IGRF's for a magnetometer; -90 for an
        accelerometer, the default there): needed by the planar model and to resolve the mirror
        solution of yaw-only data.
    robust : bool
        Huber-weighted refinement (outliers down-weighted).
    bias_prior_std, scale_prior_std, misalignment_prior_std : float, optional
        Prior standard deviations of the parameters (bias in the data unit; scale factors;
        angles in rad). Default: the sensor's datasheet class, as for ``adsim calibrate`` on a
        run (HMR2300: 5000 nT, 0.01, 0.01 rad; IMU400 accelerometer: 0.05 g, 0.01, 0.01 rad).
        Held parameters stay at their nominal values with this sigma, carried into the
        covariance.
    support_ratio : float, optional
        A parameter counts as determined by the data when its Cramer-Rao sigma is at most
        this fraction of its prior sigma (default 0.5); ``model="auto"`` uses it.
    map_prior : bool
        MAP estimate with the prior (default, as for runs): a result more than 5 prior sigma
        from nominal is refused. False: bare maximum likelihood.
    stability_blocks : int
        Consecutive time blocks (samples in time order) that must agree before ``"auto"``
        picks a model larger than bias (default 4, as for runs; 0 turns the check off).

    Returns
    -------
    Calibration

    Raises
    ------
    CalibrationError
        Too few or degenerate samples, non-finite values, no convergence, or a fixed model the
        data cannot determine.
    ValueError
        Wrong shapes, or an unknown model or sensor name.
    TypeError
        Non-real dtypes.
    """

def load_calibration(path: _Path) -> CalibrationFile:
    """Read a cal.json (as written by ``adsim calibrate`` or :func:`save_calibration`).

    Raises
    ------
    FileNotFoundError, PermissionError, OSError
        The file cannot be read.
    CalibrationError
        Not a valid calibration file (the message names the file and the field).
    """

def save_calibration(
    path: _Path,
    magnetometer: Optional[Calibration] = None,
    accelerometer: Optional[Calibration] = None,
) -> None:
    """Write a cal.json with either or both sensors (the CLI and the logger read it).

    Raises
    ------
    ValueError
        Neither calibration given, or a calibration given for the other sensor.
    OSError
        The file cannot be written.
    """

# --- device decoders --------------------------------------------------------------------------

_Frames = dict[str, Any]

@final
class Hmr2300Decoder:
    """Streaming decoder of Honeywell HMR2300 output (ASCII or binary, detected from the
    bytes). Feed it chunks as read from the port, cut anywhere.

    Neither format has a checksum: a line or frame whose field jumps from the last sample
    further than a real field can move between two samples (300 deg/s of the strongest Earth
    field) is dropped as ``implausible``. ``rate_sps``, the unit's sample rate when it was set
    up to stream at it, sets that bound to one period of this rate (1000 counts at 50/s);
    without it, to one period of the slowest rate (10/s: 5000 counts). A ``rate_sps`` that is
    not an integer from 1 to 65535 is a ValueError naming it."""

    def __new__(cls, rate_sps: Optional[int] = None) -> "Hmr2300Decoder": ...
    def feed(self, data: Union[bytes, bytearray]) -> _Frames:
        """Decode a chunk.

        Returns
        -------
        dict
            ``counts`` (M, 3) int16, ``field_nt`` (M, 3) float64 (sensor frame, 15000 counts
            per gauss), ``saturated`` (M,) bool, and ``errors``: a list of (kind, message) for
            the byte stretches dropped (kinds: framing, checksum, length, range, saturation,
            unsupported, buffer_full, implausible).
        """
    def finish(self) -> _Frames:
        """End of input: deliver or drop what is held (same dict as :meth:`feed`)."""
    @property
    def format(self) -> Optional[str]:
        """"ascii" or "binary" once detected."""
    @property
    def pending(self) -> int:
        """Bytes held, waiting for the rest of a frame."""
    @property
    def stats(self) -> dict[str, Any]:
        """bytes_in, frame_bytes, dropped_bytes, frames, and errors (counts by kind)."""

@final
class Imu400Decoder:
    """Streaming decoder of Crossbow IMU400-family packets (0xFF header, 18 bytes)."""

    def __new__(
        cls,
        mode: Literal["scaled", "voltage"] = "scaled",
        accel_range_g: Optional[float] = None,
        rate_range_dps: Optional[float] = None,
        accel_sign: Optional[float] = None,
    ) -> "Imu400Decoder":
        """``accel_range_g``, ``rate_range_dps`` (the unit's GR and RR) and ``accel_sign``
        (+1 or -1 so a level unit at rest reads (0, 0, -g)) default to the IMU400CD's."""
    def feed(self, data: Union[bytes, bytearray]) -> _Frames:
        """Decode a chunk.

        Returns
        -------
        dict
            ``rate_raw``, ``accel_raw`` (M, 3) int16, ``temp_raw``, ``counter`` (M,) uint16;
            in scaled mode ``rate_rps``, ``specific_force_mps2`` (M, 3) and ``temperature_c``
            (M,); in voltage mode ``gyro_v``, ``accel_v`` (M, 3) and ``temp_v`` (M,), volts;
            and ``errors``: (kind, message) pairs.
        """
    def finish(self) -> _Frames:
        """End of input: deliver or drop what is held."""
    @property
    def pending(self) -> int:
        """Bytes held, waiting for the rest of a packet."""
    @property
    def stats(self) -> dict[str, Any]:
        """bytes_in, frame_bytes, dropped_bytes, frames, and errors (counts by kind)."""

@final
class Z12Decoder:
    """Streaming decoder of Ashtech Z-12 output (NMEA GGA/GSA/RMC/VTG/ZDA/GSV, $PASHR),
    merging each epoch's sentences into a fix; fixes with PDOP >= ``pdop_limit`` are marked
    not usable."""

    def __new__(cls, pdop_limit: Optional[float] = None) -> "Z12Decoder":
        """``pdop_limit`` defaults to 5 (the experiment's)."""
    def feed(self, data: Union[bytes, bytearray]) -> _Frames:
        """Decode a chunk.

        Returns
        -------
        dict
            ``sentences``: the type of each sentence decoded; ``fixes``: one dict per completed
            epoch (time_unix_ns, lat_deg, lon_deg, height_m (ellipsoidal), pdop, hdop, vdop,
            satellites, velocity_ned_mps, usable, ...); ``errors``: (kind, message) pairs.
        """
    def finish(self) -> _Frames:
        """End of input: the last line and the last epoch's fix."""
    @property
    def stats(self) -> dict[str, Any]:
        """bytes_in, frame_bytes, dropped_bytes, frames, and errors (counts by kind)."""

# --- run files --------------------------------------------------------------------------------

@final
class Channel:
    """One channel of a run: named numpy columns of equal length N, in file order.

    Columns are attributes (``run.mag.field_nt``) and items (``run.mag["field_nt"]``);
    ``keys()`` lists them. ``log_time_ns`` (int64, ns since the Unix epoch, UTC) is the host
    receive time of each message.
    """

    @property
    def topic(self) -> str:
        """The MCAP topic (or "epochs", "uncalibrated", "calibrated")."""
    def keys(self) -> list[str]:
        """Column names."""
    def __len__(self) -> int: ...
    def __getattr__(self, name: str) -> npt.NDArray[Any]: ...
    def __getitem__(self, name: str, /) -> npt.NDArray[Any]: ...
    def to_pandas(self) -> Any:
        """A pandas DataFrame indexed by the log time (UTC, named "time"); (N, k) columns
        become ``name_x/y/z`` (``q_w/x/y/z``, ``euler_deg_roll/pitch/heading``) or
        ``name_0..``. Needs pandas."""

@final
class Run:
    """A run file read into memory (see :func:`read_run`)."""

    @property
    def path(self) -> "pathlib.Path":
        """The file."""
    @property
    def mag(self) -> Channel:
        """``/mag``: log_time_ns; field_nt (N, 3) float64 (sensor frame, uncalibrated); counts
        (N, 3) int16; saturated (N,) bool."""
    @property
    def imu(self) -> Channel:
        """``/imu``: log_time_ns; rate_rps, specific_force_mps2 (N, 3); temperature_c (N,);
        counter (N,) uint16."""
    @property
    def gps(self) -> Channel:
        """``/gps/fix``: log_time_ns, publish_time_ns (the fix's UTC time); lat_deg, lon_deg,
        height_m (WGS-84 ellipsoidal); pdop, hdop, vdop, satellites (NaN where absent);
        velocity_ned_mps (N, 3); usable (N,) bool."""
    @property
    def attitude_uncalibrated(self) -> Channel:
        """``/attitude/uncalibrated``: log_time_ns; q (N, 4) w, x, y, z; euler_deg,
        euler_std_deg (N, 3) roll, pitch, heading; covariance (N, 3, 3) rad^2; loss;
        no_fix, stale_fix, reconstructed_time, degenerate_geometry, accel_rejected,
        mag_rejected (N,) bool (the last two: the filter's gating, false elsewhere)."""
    @property
    def attitude_calibrated(self) -> Channel:
        """``/attitude/calibrated``: as :attr:`attitude_uncalibrated`."""
    @property
    def attitude_filtered(self) -> Channel:
        """``/attitude/filtered``: the gyro-aided filter's attitude, as
        :attr:`attitude_uncalibrated` (loss is NaN; accel_rejected, mag_rejected: the epoch's
        update was gated out)."""
    @property
    def log(self) -> list[tuple[int, str, str, str]]:
        """``/log``: (log_time_ns, level, name, message)."""
    @property
    def truth(self) -> dict[str, list[tuple[int, Any]]]:
        """``/truth/<suffix>`` of simulated runs: suffix -> [(log_time_ns, value)]."""
    @property
    def raw(self) -> dict[str, tuple[npt.NDArray[np.int64], list[bytes]]]:
        """``/<device>/raw``: device ("mag", "imu", "gps") -> (log_time_ns, chunks as read)."""
    @property
    def tx(self) -> dict[str, tuple[npt.NDArray[np.int64], list[bytes]]]:
        """``/<device>/tx``: bytes sent to each device, as :attr:`raw`."""
    @property
    def raw_buffers(
        self,
    ) -> dict[str, tuple[npt.NDArray[np.int64], bytes, npt.NDArray[np.int64]]]:
        """``/<device>/raw`` in one buffer per device: device -> (log_time_ns (N,) int64, data
        bytes, offsets (N + 1,) int64); chunk ``i`` is ``data[offsets[i]:offsets[i + 1]]``
        (what ``raw[device][1][i]`` holds), and ``data`` is the device's byte stream."""
    @property
    def tx_buffers(
        self,
    ) -> dict[str, tuple[npt.NDArray[np.int64], bytes, npt.NDArray[np.int64]]]:
        """``/<device>/tx`` in one buffer per device, as :attr:`raw_buffers`."""
    @property
    def bad_messages(self) -> list[str]:
        """Messages whose payload did not decode (skipped)."""
    @property
    def truncated(self) -> Optional[str]:
        """How the file ended if it was cut (a killed logger); the messages before the cut are
        all there. None for a clean file."""
    @property
    def metadata(self) -> dict[str, dict[str, str]]:
        """MCAP metadata records (clean files only)."""
    @property
    def attachments(self) -> dict[str, bytes]:
        """Attachments by name, e.g. "config.json", "cal.json" (clean files only)."""
    def to_pandas(self) -> dict[str, Any]:
        """The six channels as pandas DataFrames, by attribute name. Needs pandas."""

def read_run(path: _Path) -> Run:
    """Read a run file (MCAP, as written by ``adsim live`` or ``adsim simulate``).

    A file cut short (a killed logger) reads up to the cut: :attr:`Run.truncated` says where.

    Raises
    ------
    FileNotFoundError, PermissionError, OSError
        The file cannot be opened.
    RunFileError
        Not an MCAP file, or unreadable MCAP.
    """

@final
class RunAttitude:
    """The attitude of every aligned epoch of a run (see :func:`attitude`)."""

    @property
    def epochs(self) -> Channel:
        """The aligned inputs: log_time_ns (the epoch = the IMU sample's receive time); mag_nt,
        accel_mps2, rate_rps (N, 3), sensor frame, uncalibrated; mag_reference_ned_nt (N, 3)
        (IGRF-14); gravity_mps2; lat_deg, lon_deg, height_m of the reference; flags
        no_usable_fix, site_reference, stale_fix, reconstructed_time."""
    @property
    def uncalibrated(self) -> Channel:
        """QUEST on the raw vectors: log_time_ns; q (N, 4); euler_deg, euler_std_deg (N, 3)
        roll, pitch, heading; covariance (N, 3, 3) rad^2; loss; valid (rows are NaN where
        QUEST failed)."""
    @property
    def calibrated(self) -> Optional[Channel]:
        """QUEST on the calibrated vectors, as :attr:`uncalibrated` (None without a
        calibration)."""
    @property
    def uncalibrated_errors(self) -> list[Optional[str]]:
        """Why each epoch's uncalibrated solution failed (None where it did not)."""
    @property
    def calibrated_errors(self) -> list[Optional[str]]:
        """Why each epoch's calibrated solution failed."""
    @property
    def align_stats(self) -> dict[str, int]:
        """The aligner's counters: epochs, epochs_without_usable_fix, dropped samples by cause,
        fixes, usable_fixes, ..."""
    @property
    def truncated(self) -> Optional[str]:
        """How the run file ended if it was cut."""
    @property
    def estimator(self) -> str:
        """The estimator used: "quest", "filter" or "smoother"."""
    @property
    def filtered(self) -> Optional[Channel]:
        """The gyro-aided filter's (or smoother's) attitude of every epoch, None for the quest
        estimator: log_time_ns; q (N, 4); euler_deg, euler_std_deg (N, 3); covariance
        (N, 3, 3) rad^2; gyro_bias_rps (N, 3); rejected_accel, rejected_mag (N,) bool (the
        epoch's update was gated out); valid (rows are NaN before the filter has initialised)."""
    @property
    def filter_inputs(self) -> Optional[Channel]:
        """What the filter was given, body frame: t_s (seconds since the first epoch);
        gyro_rps, accel_mps2 (scaled to the filter's gravity, the vehicle's acceleration from
        the GPS velocity removed), mag_nt (calibrated) (N, 3); accel_reference_sigma_mps2 (N,)
        the sigma of that acceleration (0 where none was removed). With :attr:`filter_setup`,
        :func:`track` on these (``accel_reference_sigma=``) gives :attr:`filtered` again."""
    @property
    def filter_setup(self) -> Optional[dict[str, Any]]:
        """The filter's set-up as :func:`track` keywords: mag_reference (NED, nT), mag_sigma,
        accel_sigma (rad, from the calibrated sensors' sigma including the calibration
        covariance), gyro_noise, gyro_bias_instability, mag_delay_sigma, mag_timing_jitter
        (seconds); None for the quest estimator."""
    def __len__(self) -> int: ...

def attitude(
    run: Union[Run, _Path],
    calibration: Union[CalibrationFile, Calibration, _Path, None] = None,
    *,
    site: Optional[tuple[float, float, float]] = None,
    pdop_limit: Optional[float] = None,
    mag_weight: Optional[float] = None,
    accel_weight: Optional[float] = None,
    mag_noise_nt: Optional[float] = None,
    accel_noise_mps2: Optional[float] = None,
    accel_dynamic_mps2: Optional[float] = None,
    reference_sigma_nt: Optional[float] = None,
    estimator: Optional[Literal["quest", "filter", "smoother"]] = None,
    reference_sigma_ned_nt: Optional[tuple[float, float, float]] = None,
) -> RunAttitude:
    """The attitude of a run, epoch by epoch: the same epochs and numbers as
    ``adsim attitude`` (the same library job, aligner and pipeline, in Rust).

    Parameters
    ----------
    run : Run or path
        The run file.
    calibration : CalibrationFile, Calibration, path to a cal.json, or None
        With one, the calibrated solution is computed too.
    site : (lat_deg, lon_deg, height_m), optional
        Reference position while the run has no usable GPS fix.
    pdop_limit, mag_weight, accel_weight, mag_noise_nt, accel_noise_mps2,
    accel_dynamic_mps2, reference_sigma_nt : float, optional
        As the CLI options of the same names; None keeps the CLI's default (PDOP 5, weights
        0.625 / 0.375, 7 nT, 0.0098 m/s^2, 0.05 m/s^2). ``reference_sigma_nt`` is one sigma
        on every axis; None: the per-axis one of ``reference_sigma_ned_nt``.
    reference_sigma_ned_nt : (north, east, down), optional
        Local field minus IGRF per NED axis, nT, as ``--reference-sigma-ned-nt``; None: 87, 73,
        114 (IGRF against ground observatories). Not with ``reference_sigma_nt``.
    estimator : {"quest", "filter", "smoother"}, optional
        As ``adsim attitude --estimator``: "filter" or "smoother" add the gyro-aided attitude
        (:attr:`RunAttitude.filtered`) and need a calibration. Default: "filter" when a
        calibration is given and the run has angular rates, else "quest".

    Raises
    ------
    FileNotFoundError, OSError
        The file cannot be opened.
    RunFileError
        No magnetometer or IMU samples in the run, samples that do not decode, a file unreadable
        well before its end, or no epoch aligned (no usable fix and no ``site``).
    ValueError
        Invalid options or calibration; a gyro-aided estimator without a calibration or on a run
        without angular rates.
    """

def info(run: Union[Run, _Path], *, receive_jitter: float = 0.1, max_gaps: int = 5) -> dict[str, Any]:
    """What a run file holds, as ``adsim info --format json`` prints it.

    Parameters
    ----------
    run : Run or path
        The run file.
    receive_jitter : float, optional
        Host receive jitter, s: a silence longer than a channel's sample period plus this is a
        gap (default 0.1). ``/log`` and the bytes sent to the devices have no period: their
        ``gap_limit_s`` is None and they have no gaps.
    max_gaps : int, optional
        Gaps listed per channel in ``largest_gaps``, the largest first (default 5).

    Returns
    -------
    dict
        ``file``, ``bytes``, ``messages``, ``start_log_time_ns``, ``end_log_time_ns``,
        ``duration_s``; ``channels``: a list of dicts with ``topic``, ``schema``,
        ``messages``, ``bad_messages``, ``first_log_time_ns``, ``last_log_time_ns``,
        ``rate_hz`` (None with fewer than two messages), ``gaps`` (count), ``gap_limit_s``,
        ``largest_gaps`` (``log_time_ns``, ``length_s``); ``decode_errors``: ``name``,
        ``kind``, ``count`` from ``/log``; ``read_errors``: messages that could not be read;
        ``truncated``: how the file ended if it was cut, else None.

    Raises
    ------
    FileNotFoundError, OSError
        The file cannot be opened.
    RunFileError
        Not an MCAP file.
    ValueError
        A negative or non-finite ``receive_jitter``.
    """

def calibrate_run(
    run: Union[Run, _Path],
    *,
    site: Optional[tuple[float, float, float]] = None,
    pdop_limit: Optional[float] = None,
    mag_noise_nt: Optional[float] = None,
    accel_noise_mps2: Optional[float] = None,
    reference_sigma_nt: Optional[float] = None,
    reference_sigma_ned_nt: Optional[tuple[float, float, float]] = None,
) -> tuple[CalibrationFile, list[str]]:
    """Calibrates both sensors of a run exactly as ``adsim calibrate RUN.mcap`` does.

    Magnetometer against |IGRF-14| per sample along the path (the planar model rejected when the
    accelerometer shows tilt), accelerometer against WGS-84 gravity on static intervals (full ->
    scale -> bias), or on level-only data its bias along gravity from the magnitude and the
    horizontal bias from the magnetometer-accelerometer dot product.

    Parameters
    ----------
    site : (lat_deg, lon_deg, height_m), optional
        Reference position while the run has no usable GPS fix.
    pdop_limit : float, optional
        Fixes with PDOP at or above this are not used.
    mag_noise_nt, accel_noise_mps2 : float, optional
        Sensor noise per axis (nT, m/s^2).
    reference_sigma_nt : float, optional
        Local field minus IGRF (nT), one sigma on every axis; None: the per-axis one.
    reference_sigma_ned_nt : (north, east, down), optional
        Local field minus IGRF per NED axis (nT); None: 87, 73, 114. The magnitude the
        magnetometer is calibrated against takes its projection on the field's direction.
        Not with ``reference_sigma_nt``.

    Returns
    -------
    calibration : CalibrationFile
        What ``adsim calibrate RUN.mcap -o cal.json`` writes.
    notes : list of str
        How each sensor was obtained where not by the ellipsoid solver alone, prefixed by the
        sensor ("magnetometer: planar model rejected: ...", "accelerometer: level-only data ...",
        "accelerometer: not calibrated: ...").

    Raises
    ------
    RunFileError
        Not a readable run.
    CalibrationError
        No reference field (no usable fix and no site), or neither sensor could be calibrated.
    """

def calibration_data(
    run: Union[Run, _Path],
    sensor: Literal["mag", "accel"] = "mag",
    *,
    site: Optional[tuple[float, float, float]] = None,
    pdop_limit: Optional[float] = None,
) -> tuple[_Float, _Float]:
    """The calibration data ``adsim calibrate`` takes from a run.

    Returns
    -------
    samples : ndarray, float64, shape (N, 3)
        Magnetometer samples (nT), or accelerometer samples on static intervals (m/s^2).
    reference : ndarray, float64, shape (N,)
        |IGRF-14| at the latest usable fix (nT), or WGS-84 normal gravity (m/s^2).
    """

# --- gyro-aided attitude -------------------------------------------------------------------------

@final
class Track:
    """The gyro-aided attitude of every input row (see :func:`track`).

    Rows before the filter has initialised (it waits for an accelerometer and a magnetometer
    sample) and rows after a gap until it re-initialises are NaN.
    """

    @property
    def q(self) -> _Float:
        """(N, 4) float64: w, x, y, z of ``ned_from_body``, w >= 0."""
    @property
    def covariance(self) -> _Float:
        """(N, 3, 3) float64: covariance of the body-frame attitude error angle, rad^2."""
    @property
    def gyro_bias(self) -> _Float:
        """(N, 3) float64: estimated gyro bias, rad/s (the gyro reads rate + bias)."""
    @property
    def rejected_accel(self) -> npt.NDArray[np.bool_]:
        """(N,) bool: the row's accelerometer sample was gated out."""
    @property
    def rejected_mag(self) -> npt.NDArray[np.bool_]:
        """(N,) bool: the row's magnetometer sample was gated out or judged disturbed."""

def track(
    t: _ArrayLike,
    gyro: _ArrayLike,
    accel: _ArrayLike,
    mag: _ArrayLike,
    *,
    mag_reference: Optional[_ArrayLike] = None,
    mode: Literal["filter", "smoother"] = "filter",
    gyro_noise: Optional[float] = None,
    gyro_bias_instability: Optional[float] = None,
    accel_sigma: Optional[float] = None,
    mag_sigma: Optional[float] = None,
    accel_constant_cov: Optional[_ArrayLike] = None,
    mag_constant_cov: Optional[_ArrayLike] = None,
    mag_reference_cov: Optional[_ArrayLike] = None,
    accel_reference_sigma: Optional[_ArrayLike] = None,
    mag_delay_sigma: Optional[float] = None,
    mag_timing_jitter: Optional[float] = None,
) -> Track:
    """Gyro-aided attitude: a multiplicative EKF over the gyro rates, or its RTS smoother.

    The filter (``adsim_core::filter``) propagates the attitude with the gyro, corrects it with
    the gravity direction (the specific force low-passed in an almost-inertial frame) and with
    the magnetic field, gates outliers with a chi-square test, down-weights the accelerometer
    when ``|f|`` departs from g or the rate implies a centripetal acceleration, rejects the
    magnetometer when ``|m|`` or the dip departs from the reference, and learns the gyro bias
    (also from rest). It starts from QUEST and re-initialises after a gyro gap (> 1 s).

    Args:
        t: (N,) seconds, non-decreasing.
        gyro: (N, 3) angular rate, rad/s, body frame; rows with NaN are missing samples.
        accel: (N, 3) specific force, m/s^2, body frame: reads +g upwards at rest
            (``(0, 0, -g)`` in NED, as adsim's devices); NaN rows are missing samples.
        mag: (N, 3) magnetic field in any unit, body frame; NaN rows where there is no sample.
        mag_reference: (3,) NED reference field in the unit of ``mag``; then the field is a
            full vector observation (heading-only when the dip is disturbed). ``None``: heading
            from the horizontal component (magnetic north), the dip estimated from the data.
        mode: ``"filter"`` (causal, as ``adsim live``) or ``"smoother"`` (forward filter and
            backward Rauch-Tung-Striebel pass, with its covariance, run twice: the second pass
            removes the magnetometer's delay behind the gyro estimated from the first, and
            uses the specific force low-passed forwards and backwards).
        gyro_noise: angle random walk, rad/sqrt(s) (default: the IMU400's 2.25 deg/sqrt(h)).
        gyro_bias_instability: bias instability, rad/s (default 0.01 deg/s over 100 s).
        accel_sigma: direction sigma of the low-passed specific force, rad (default 0.0015).
        mag_sigma: direction sigma of the time-decorrelating part of the magnetic field's
            error, rad (default 0.04; the orientation-dependent part, 0.02 rad, adds to it).
        accel_constant_cov: (12, 12) covariance of the accelerometer's constant error, carried
            as Schmidt consider states so that the filter's sigma covers it: the corrected
            vector is ``h + G h + d`` (a calibration's error), the 12 values ``d/|h|`` and ``G``
            row by row, body frame. ``None``: none (the sigma then averages every error).
        mag_constant_cov: the same for the magnetometer.
        mag_reference_cov: (3, 3) covariance (rad^2, NED) of the reference field's direction
            error, with ``mag_reference`` only.
        accel_reference_sigma: (N,) sigma, m/s^2 per horizontal axis, of the vehicle's own
            acceleration already removed from each row's ``accel`` (as :func:`attitude` does
            with the GPS velocity: its ``filter_inputs.accel_reference_sigma_mps2``); added to
            the accelerometer update's variance as a tilt sigma/g. ``None``: zero (nothing
            removed).
        mag_delay_sigma: sigma, seconds, of the magnetometer's constant delay behind the gyro,
            carried as a consider state whose sensitivity is the field's turn ``w x m`` (a
            delayed field during a turn is trusted less). ``None``: 0 (none). :func:`attitude`
            uses the HMR2300 ASCII frame's 14.6 ms (its ``filter_setup``).
        mag_timing_jitter: sigma, seconds, of the field's age from one sample to the next
            (a serial read's latency), white: adds ``(sigma |w x m|)^2`` to the magnetometer
            update's variance. ``None``: 0 (none). :func:`attitude` uses 6.5 ms (a USB
            adapter's 16 ms latency timer on both stamps).

    Returns:
        :class:`Track`.

    Raises:
        ValueError: wrong shapes, ``t`` not finite or decreasing, an unknown ``mode``, a
            negative or non-finite noise parameter, a zero or non-finite ``mag_reference``, a
            constant-error covariance that is not symmetric positive semi-definite, an
            ``accel_reference_sigma`` value that is negative or not finite.
    """

# --- emulated devices -------------------------------------------------------------------------

@final
class Emulator:
    """Emulated devices on pseudo-terminals: an HMR2300, an IMU400 and a Z-12 playing a simulated
    run, as ``adsim emulate`` does, for testing code that talks to the devices without hardware.

    The devices start when the object is made and answer on their ports as the real units do
    (same power-up states, commands and replies as the logger expects; the physics of
    ``adsim simulate`` for the same scenario and seed). Stop them with :meth:`stop`, or use the
    object as a context manager.
    """

    def __new__(
        cls,
        scenario: Literal["street", "table", "table-slew"] = "table",
        *,
        seed: int = 1,
        speed: float = 1.0,
        duration: Optional[float] = None,
        devices: Sequence[Literal["mag", "imu", "gps"]] = ...,
        link_dir: Optional[_Path] = None,
        record_dir: Optional[_Path] = None,
        garbage: float = 0.0,
        line_noise: float = 0.0,
        unplug: Sequence[str] = ...,
        power_cycle: Sequence[str] = ...,
        baud: Optional[Mapping[str, int]] = None,
        linger: float = 0.0,
    ) -> "Emulator":
        """Start the emulated devices.

        Parameters
        ----------
        scenario : {"street", "table", "table-slew"}
            What the emulated vehicle does.
        seed : int
            Seed of the world and the noise (the world of ``adsim simulate --seed``).
        speed : float
            Simulated seconds per wall second; the links speed up too.
        duration : float, optional
            Stop after this many simulated seconds (default: the scenario's length).
        devices : sequence of {"mag", "imu", "gps"}
            Which devices to emulate (default: all three).
        link_dir : path, optional
            Make symlinks ``link_dir/mag``, ``imu``, ``gps`` to the ports.
        record_dir : path, optional
            Record every byte sent (``<dev>.out``) and received (``<dev>.in``).
        garbage : float
            Insert a few garbage bytes after this fraction of frames (0..1), streamed or sent
            in reply (the IMU400's answers to polls).
        line_noise : float
            Overwrite 1-4 bytes of this fraction of frames (0..1) with random bytes, streamed
            or sent in reply.
        unplug : sequence of str
            Unplug a device, ``"DEVICE:AT_S:FOR_S[:renamed]"`` in wall seconds (e.g.
            ``"imu:3:1.5"``), as ``adsim emulate --unplug``: its port vanishes and comes back,
            the device in its power-up state; with ``:renamed`` under another name (the
            ``link_dir`` link follows; the link is gone while the device is).
        power_cycle : sequence of str
            Switch a device off and on, ``"DEVICE:AT_S:FOR_S"`` (e.g. ``"mag:8:3"``), as
            ``adsim emulate --power-cycle``: the port stays, the device comes back in its
            power-up state (the HMR2300 with its start-up text, the IMU400 in voltage mode).
        baud : dict of str to int, optional
            A device set to another baud rate than its usual one (e.g. ``{"gps": 19200}``), as
            ``adsim emulate --baud``: a host at another rate reads framing garbage.
        linger : float
            After :meth:`stop` or the end, keep the ports open and silent this many seconds,
            so a logger reads everything that was sent.

        Raises
        ------
        ValueError
            An unknown scenario or device, or an option out of range.
        OSError
            The pseudo-terminals or the directories could not be made.
        """
    @property
    def paths(self) -> dict[str, str]:
        """The pseudo-terminal of each running device, by name (``"mag"``, ``"imu"``,
        ``"gps"``). Open it as a serial port (any baud rate: a pseudo-terminal has none).
        Empty once stopped."""
    @property
    def running(self) -> bool:
        """Whether any device is still running (False after :meth:`stop` or the end of the
        scenario)."""
    @property
    def log(self) -> list[str]:
        """What the devices reported (e.g. output dropped because nobody read a port)."""
    def stop(self) -> None:
        """Stop the devices and wait for them (the GIL is released meanwhile). Calling it again
        does nothing.

        Raises
        ------
        AdsimError
            A device failed while running (the message says which and why).
        OSError
            A port could not be read or written.
        """
    def __enter__(self) -> "Emulator": ...
    def __exit__(self, *args: object) -> bool: ...
# --- the live session ----------------------------------------------------------------------------

@final
class LiveAttitude:
    """One attitude solution of a live epoch (QUEST uncalibrated or calibrated, or the filter)."""

    @property
    def q(self) -> _Float:
        """(4,) float64: w, x, y, z of ``ned_from_body``, w >= 0."""
    @property
    def roll_deg(self) -> float:
        """Roll, degrees, (-180, 180]."""
    @property
    def pitch_deg(self) -> float:
        """Pitch, degrees, [-90, 90]."""
    @property
    def heading_deg(self) -> float:
        """Heading, degrees, [0, 360) clockwise from true north."""
    @property
    def std_deg(self) -> _Float:
        """(3,) float64: 1-sigma of roll, pitch, heading, degrees."""
    @property
    def covariance(self) -> _Float:
        """(3, 3) float64: covariance of the body-frame attitude error angle, rad^2."""
    @property
    def rejected_accel(self) -> bool:
        """Filtered only: this epoch's accelerometer update was gated out (False otherwise)."""
    @property
    def rejected_mag(self) -> bool:
        """Filtered only: this epoch's magnetometer update was gated out or judged disturbed."""

@final
class LiveEpoch:
    """One epoch of a live session: the IMU sample's time and the attitude solutions."""

    @property
    def t_ns(self) -> int:
        """Epoch time: the IMU sample's receive time, ns since the Unix epoch (UTC)."""
    @property
    def t(self) -> float:
        """Epoch time, seconds since the Unix epoch (UTC)."""
    @property
    def uncalibrated(self) -> Optional[LiveAttitude]:
        """QUEST from the uncalibrated sensors (None where it has no solution)."""
    @property
    def calibrated(self) -> Optional[LiveAttitude]:
        """QUEST from the calibrated sensors (None without a calibration)."""
    @property
    def filtered(self) -> Optional[LiveAttitude]:
        """The gyro-aided filter (None until it has initialised, or with ``filter=False``)."""
    @property
    def flags(self) -> list[str]:
        """Conditions of the epoch: ``no_usable_fix``, ``site_reference``, ``stale_fix``."""
    @property
    def best(self) -> Optional[LiveAttitude]:
        """The best solution there is: filtered, else calibrated, else uncalibrated (or None)."""

@final
class LiveSession:
    """A running live session (see :func:`live`).

    Iterating gives a :class:`LiveEpoch` per epoch (the IMU's rate) until the session ends;
    each wait releases the GIL and lets Ctrl-C through. The session records on its own thread,
    so a slow loop never stalls the recording: when more than ``buffer`` events wait, the oldest
    are dropped (counted in ``status["events_dropped"]``) and the loop sees the latest epochs.
    Used as a context manager it stops on exit.
    """

    @property
    def output(self) -> "pathlib.Path":
        """The run file being written."""
    @property
    def status(self) -> dict[str, Any]:
        """Counters now: raw_bytes, decoded, decode_errors (per device), attitudes (per solution),
        events_dropped, and the filter's gating counts."""
    @property
    def log(self) -> list[str]:
        """The session's log lines so far (device events, warnings), the last 1000."""
    def next(self, timeout: Optional[float] = None) -> Optional[LiveEpoch]:
        """The next epoch, waiting up to ``timeout`` seconds (None: until there is one); None when
        the time is up or the session has ended."""
    def __iter__(self) -> "LiveSession": ...
    def __next__(self) -> LiveEpoch: ...
    def stop(self) -> dict[str, Any]:
        """Ends the session: the ports are closed, what was read is recorded, the run file is
        finished. Returns the summary (output, reason, duration_s and the final counters).
        Calling it again returns the same summary."""
    def __enter__(self) -> "LiveSession": ...
    def __exit__(self, *_args: object) -> bool: ...

def live(
    mag: Optional[_Path] = None,
    imu: Optional[_Path] = None,
    gps: Optional[_Path] = None,
    *,
    output: _Path,
    calibration: Optional[Union[CalibrationFile, _Path]] = None,
    config: Optional[_Path] = None,
    site: Optional[Sequence[float]] = None,
    listen_only: bool = False,
    filter: bool = True,
    open_timeout: float = 10.0,
    buffer: int = 4096,
    detect: Optional[Sequence[_Path]] = None,
) -> LiveSession:
    """Starts a live session and waits (without the GIL) until it records.

    The same session as ``adsim live`` (``adsim_io::engine::session``): it opens the ports,
    sets the devices up (HMR2300 continuous, IMU400 polled at 20 Hz, Z-12 NMEA) unless
    ``listen_only``, and records everything to ``output`` while it computes QUEST attitude
    (uncalibrated, and calibrated with ``calibration``) and, with a calibration, the gyro-aided
    filter (``/attitude/filtered``) at every epoch.

    Example::

        with adsim.live(mag="/dev/ttyUSB0", imu="/dev/ttyUSB1", output="run.mcap") as s:
            for epoch in s:
                print(epoch.best.heading_deg)

    Args:
        mag, imu, gps: the port of each device (any path: /dev/ttyUSB0, /dev/pts/3); a device
            left out is not used (or comes from ``config``).
        output: the run file to write.
        calibration: a :class:`CalibrationFile` or the path of a cal.json.
        config: an ``adsim live`` configuration file (TOML: baud rates, ranges, alignments,
            weights, site); the arguments given here win.
        site: (lat_deg, lon_deg, height_m): the reference position until a usable fix arrives
            (without it the first epochs wait for a fix).
        listen_only: send nothing to the devices (no set-up, no polls).
        filter: run the gyro-aided filter (``LiveEpoch.filtered``, ``/attitude/filtered``).
        open_timeout: seconds for every port to open; a port not open by then raises and no
            run is written.
        buffer: events kept for a slow loop before the oldest are dropped.
        detect: ports whose device is not known: each is found by listening at each baud rate
            and then probing with each device's own commands, as ``adsim live PORT`` does.

    Returns:
        :class:`LiveSession`, recording.

    Raises:
        ValueError: no port, a port given twice, a bad configuration or calibration.
        AdsimError: a port not open within ``open_timeout`` (no run written), a run file that
            cannot be created or written.
    """
