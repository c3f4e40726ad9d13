"""adsim: attitude determination for satellite attitude simulators, from Python.

numpy in, numpy out, over the same Rust core as the ``adsim`` command line: QUEST with its
covariance, Euler angles, IGRF-14 and WGS-84 gravity, the ellipsoid calibration and the CLI's
``cal.json``, the device decoders, and MCAP run files. The API reference is the stub
``adsim/_adsim.pyi`` (shapes, dtypes and units of every argument).

Conventions: NED reference frame, FRD body frame; quaternions (w, x, y, z) of ``ned_from_body``
with w >= 0; nT, m/s^2, rad/s, rad; times in ns since the Unix epoch (UTC).
"""

from adsim import _adsim
from adsim._adsim import *  # noqa: F403  (the extension's __all__ lists its public names)

__all__ = list(_adsim.__all__)
