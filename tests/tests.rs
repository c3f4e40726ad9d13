//! End-to-end tests of the `adsim` binary. One test binary; one module per topic.

// Shared harness: a fresh directory and a command runner that prints full context on failure.
mod util;

// The command line itself: usage errors, version.
mod cli;

// The offline pipeline end to end: simulate, calibrate, attitude against the truth.
mod pipeline;
// The filter's σ on calibrated runs: Monte Carlo NEES over seeds and scenarios.
mod filter_consistency;
// `adsim attitude` as the library run job: the gyro-aided estimator, CSV columns, run copy, read errors.
mod attitude_jobs;
// `adsim field` and `adsim gravity`: IGRF-14 and WGS-84 reference values.
mod field;

// `adsim live` on emulated devices over pseudo-terminals: bytes, attitude, faults, signals, detection.
mod live_pty;
// `adsim info` / `adsim export` on run files.
mod run_info;

// `adsim decode` on HMR2300 and IMU400 captures.
mod decode;

// `adsim decode --device z12`: the AC12 capture to fixes (CSV, JSON lines, summary).
mod decode_z12;
// adsim calibrate: CSV to cal.json.
mod calibrate;

// `adsim demo` on data/sample-street.mcap.
mod demo;

// The bounded calibration sweep (the complete one is scripts/calib_sweep.sh) and split-half stability.
mod calib_sweep;
// `adsim report`: the HTML page embeds the run's own numbers; every figure as SVG.
mod report;
// `adsim recover`: truncated run files made whole again.
mod recover;
// `adsim live --foxglove` and `adsim foxglove`: a real WebSocket viewer, rates, a vanished viewer.
mod foxglove;
// Progress bars on stderr: on a terminal only, never with --quiet or a pipe.
mod progress;
// Faults on the table over ptys: line noise, a full disk, host clock steps, SIGKILL at random.
mod faults;
