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
from typing import Any, Literal, Optional, Sequence, Union, final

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
]

__version__: str
build_profile: str

_Float = npt.NDArray[np.float64]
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
