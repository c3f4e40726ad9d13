//! Processing (issue 12's `engine/` room): run jobs over whole recorded runs and the runners
//! the live session shares with them.
//!
//! - [`info`]: the summary of a run file (`adsim info`, `adsim.info`, the report's health).
//! - [`filtered`]: the gyro-aided attitude of aligned epochs ([`filtered::FilteredAttitude`]),
//!   offline and live alike.
//! - [`attitude`]: the attitude of a run and copying a run with its attitude added
//!   (`adsim attitude`, `adsim demo`, `adsim.attitude`).

#[cfg(feature = "sim")]
pub mod attitude;
pub mod filtered;
pub mod info;
