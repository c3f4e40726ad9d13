//! Processing: time alignment, the attitude pipeline, calibration files, the whole-run jobs
//! and device detection on ports.
//!
//! - [`gps_motion`]: the GPS velocity as the witness of a vehicle's acceleration (which samples
//!   the calibration may take as quasi-static).
//! - [`info`]: the summary of a run file (`adsim info`, `adsim.info`, the report's health).
//! - [`filtered`]: the gyro-aided attitude of aligned epochs ([`filtered::FilteredAttitude`]),
//!   offline and live alike.
//! - [`attitude`]: the attitude of a run and copying a run with its attitude added
//!   (`adsim attitude`, `adsim demo`, `adsim.attitude`).
//! - [`session`] (feature `live`): the live session: ports, detection, set-up, polling,
//!   recording and attitude, handing out events to whoever drives it (`adsim live`, Python's
//!   `adsim.live`), with its configuration in [`session_config`].
//!
//! **Room rule** (`scripts/check-rooms.py`): the engine may use [`crate::protocol`],
//! [`crate::run`] and [`crate::serial`], never the simulator (`crate::sim`): calibrating a real
//! run must not compile or depend on the simulation.

pub mod align;
#[cfg(feature = "mcap")]
pub mod attitude;
pub mod calfile;
#[cfg(all(feature = "serial", feature = "mcap"))]
pub mod detect;
#[cfg(feature = "mcap")]
pub mod filtered;
pub mod fixed;
pub mod gps_motion;
#[cfg(feature = "mcap")]
pub mod info;
pub mod latency;
#[cfg(feature = "mcap")]
pub mod offline;
pub mod pipeline;
#[cfg(feature = "mcap")]
pub mod runcal;
#[cfg(feature = "live")]
pub mod session;
#[cfg(feature = "live")]
pub mod session_config;

/// Recording lives in the run room (`crate::run::record`): the simulator records through it too,
/// and it needs only the protocols and the run file.
#[cfg(feature = "mcap")]
#[doc(hidden)]
pub use crate::run::record;
