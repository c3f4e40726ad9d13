//! Processing: time alignment, the attitude pipeline, calibration files, the whole-run jobs
//! (attitude of a run, calibrating a run) and device detection on ports.
//!
//! **Room rule** (`scripts/check-rooms.py`): the engine may use [`crate::protocol`],
//! [`crate::run`] and [`crate::serial`], never the simulator (`crate::sim`): calibrating a real
//! run must not compile or depend on the simulation.

pub mod align;
pub mod calfile;
#[cfg(all(feature = "serial", feature = "mcap"))]
pub mod detect;
#[cfg(feature = "mcap")]
pub mod offline;
pub mod pipeline;
#[cfg(feature = "mcap")]
pub mod runcal;

/// Recording lives in the run room (`crate::run::record`): the simulator records through it too,
/// and it needs only the protocols and the run file.
#[cfg(feature = "mcap")]
#[doc(hidden)]
pub use crate::run::record;
