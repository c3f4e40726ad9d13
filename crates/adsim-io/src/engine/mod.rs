//! Processing: what turns the devices' bytes and the run file into attitude.
//!
//! - [`filtered`]: the gyro-aided filter over the aligned epochs (`/attitude/filtered`), the one
//!   code path of the live session and of the attitude of a run.
//! - [`session`] (feature `live`): the live session: ports, detection, set-up, polling,
//!   recording and attitude, handing out events to whoever drives it (`adsim live`, Python's
//!   `adsim.live`), with its configuration in [`session_config`].

pub mod filtered;
#[cfg(feature = "live")]
pub mod session;
#[cfg(feature = "live")]
pub mod session_config;
