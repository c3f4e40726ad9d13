"""adsim: attitude determination for satellite attitude simulators, from Python.

numpy in, numpy out, over the same Rust core as the ``adsim`` command line.
"""

from adsim._adsim import __version__

__all__ = ["__version__"]
