//! The run simulator: the experiment's scenarios, recorded exactly as a live run would be.
//!
//! A [`Scenario`] is a seeded vehicle motion ([`trajectory`]) in a seeded world ([`truth`]: the
//! sensors' calibrations — the paper's for seed 0, drawn from datasheet-class spreads for every
//! other seed — a local field anomaly drawn from the site distribution the attitude assumes,
//! device noise, GPS geometry). The three devices
//! are emulated byte for byte with the project's own encoders (HMR2300 ASCII lines at 50 Hz,
//! IMU400 scaled packets polled with `G` at 20 Hz, Z-12 GGA + GSA + `$PASHR,POS` at 1 Hz), paced
//! at their baud rates and read in chunks as a host's serial reads deliver them; the chunks go
//! through [`crate::run::record::Recorder`], the live logger's path. The truth goes to `/truth/…`
//! and to the `truth_calibration.json` attachment.
//!
//! **Design decision:** the simulator writes the *bytes*, not the samples: decoding, time
//! stamping and alignment of a simulated run exercise the same code as a real one.
//!
//! Time: the street run happens on [`RUN_DATE`] (the paper's era; its exact date is not in
//! our sources) from 51 270 s GPS time of day; GPS − UTC was 15 s in 2011, so the run starts at
//! 14:14:15 UTC. The host clock is UTC.

pub mod device;
#[cfg(all(feature = "serial", unix))]
pub mod emulator;
pub mod serial;
pub mod trajectory;
pub mod truth;

use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use adsim_core::math::quat_to_wxyz;
use adsim_core::time::{decimal_year_from_unix_ns, unix_ns_from_civil};
use rand::{Rng, SeedableRng, rngs::StdRng};
use serde_json::json;

use crate::protocol::hmr2300::{Hmr2300Config, encode_ascii};
use crate::protocol::xbow::{Command as ImuCommand, ImuConfig, encode_packet};
use crate::protocol::z12::fix::DEFAULT_PDOP_LIMIT;
use crate::run::record::{MAG_RATE_METADATA_KEY, RecordStats, Recorder};
use crate::run::{Device, RunError, RunWriter};

use device::hmr2300::Hmr2300Physics;
use device::imu400::{Imu400Physics, POLL_TO_SAMPLE_S};
use device::z12::{OutputSet, Z12Physics, encode_epoch};
use device::{DeviceError, World};
use serial::{Chunk, Frame, chunk_frames};
use trajectory::{Trajectory, street_times};
pub use truth::{Truth, TruthSource};

/// The date of the simulated runs (year, month, day).
pub const RUN_DATE: (i32, u32, u32) = (2011, 9, 28);
/// GPS − UTC in 2011 (s).
pub const GPS_MINUS_UTC_S: f64 = 15.0;
/// Baud rates: HMR2300 ASCII at 19 200, IMU400 at 38 400, Z-12 at 9600.
pub const MAG_BAUD: u32 = 19_200;
/// IMU baud.
pub const IMU_BAUD: u32 = crate::protocol::xbow::DEFAULT_BAUD;
/// GPS baud.
pub const GPS_BAUD: u32 = crate::protocol::z12::DEFAULT_BAUD;
/// Rates (Hz).
pub const MAG_RATE_HZ: f64 = 50.0;
/// IMU poll rate.
pub const IMU_RATE_HZ: f64 = crate::protocol::xbow::DEFAULT_POLL_HZ;
/// Shortest run accepted (s).
pub const MIN_DURATION_S: f64 = 2.0;

/// Which experiment to simulate.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub enum Scenario {
    /// The paper's street run: a trailer towed to the main gate and back.
    Street,
    /// An air-bearing table: free yaw, tilts up to ±30°, held poses.
    Table,
    /// The table slewing and spinning without pause (up to 30°/s), the sensor head off the
    /// rotation axis: centripetal acceleration on the accelerometer (`table-slew`).
    TableSlew,
    /// A car round a block with realistic braking and cornering (up to 0.3 g), stopping once
    /// a lap (`street-dynamic`).
    StreetDynamic,
}

impl Scenario {
    /// Every scenario.
    pub const ALL: [Scenario; 4] = [
        Scenario::Street,
        Scenario::Table,
        Scenario::TableSlew,
        Scenario::StreetDynamic,
    ];

    /// `street`, `table`, `table-slew` or `street-dynamic`.
    pub fn name(self) -> &'static str {
        match self {
            Scenario::Street => "street",
            Scenario::Table => "table",
            Scenario::TableSlew => "table-slew",
            Scenario::StreetDynamic => "street-dynamic",
        }
    }

    /// One line on what it is (for help texts).
    pub fn summary(self) -> &'static str {
        match self {
            Scenario::Street => "the paper's trailer run to the main gate and back (630 s)",
            Scenario::Table => "air-bearing table: free yaw, tilts up to ±30°, held poses (168 s)",
            Scenario::TableSlew => {
                "the table slewing and spinning at up to 30°/s, sensor head off the axis"
            }
            Scenario::StreetDynamic => {
                "a car round a block, braking and cornering at up to 0.3 g, a stop each lap"
            }
        }
    }

    /// How many windows of bad GPS geometry (PDOP ≥ 5) a run of it has.
    pub fn bad_pdop_windows(self) -> usize {
        match self {
            Scenario::Street | Scenario::StreetDynamic => 3,
            Scenario::Table | Scenario::TableSlew => 1,
        }
    }

    /// From its name.
    pub fn from_name(s: &str) -> Option<Scenario> {
        match s {
            "street" => Some(Scenario::Street),
            "table" => Some(Scenario::Table),
            "table-slew" => Some(Scenario::TableSlew),
            "street-dynamic" => Some(Scenario::StreetDynamic),
            _ => None,
        }
    }
}

/// What to simulate.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct SimOptions {
    /// The scenario.
    pub scenario: Scenario,
    /// Seed of every random choice (noise, anomaly, misalignment, GPS geometry, read timing).
    pub seed: u64,
    /// Shorten the run to this many seconds (`None`: the scenario's natural length).
    pub duration_s: Option<f64>,
    /// Write the GPS stream (false: a run without GPS, to test `--site`).
    pub gps: bool,
    /// Where the true calibration comes from (`None`: [`TruthSource::for_seed`], the paper's
    /// for seed 0, drawn for every other).
    pub truth: Option<TruthSource>,
}

impl SimOptions {
    /// The scenario with seed 1, full length, with GPS.
    pub fn new(scenario: Scenario) -> SimOptions {
        SimOptions {
            scenario,
            seed: 1,
            duration_s: None,
            gps: true,
            truth: None,
        }
    }
}

/// What a simulation wrote.
#[derive(Clone, Debug, PartialEq)]
pub struct SimSummary {
    /// The scenario.
    pub scenario: Scenario,
    /// Its seed.
    pub seed: u64,
    /// Start of the run (ns since the Unix epoch, UTC).
    pub start_unix_ns: i64,
    /// Length (s).
    pub duration_s: f64,
    /// Samples sent by each device (mag lines, IMU packets, GPS epochs).
    pub frames: [u64; 3],
    /// GPS epochs with PDOP ≥ 5.
    pub high_pdop_fixes: u64,
    /// What the recorder counted.
    pub record: RecordStats,
    /// The truth.
    pub truth: Truth,
}

/// Why a simulation failed.
#[derive(Debug)]
#[non_exhaustive]
pub enum SimError {
    /// `--duration` not finite or too short.
    InvalidDuration {
        /// The value.
        duration_s: f64,
    },
    /// The field model refused the position or time.
    Reference(String),
    /// A device configuration was refused by its encoder.
    Device(String),
    /// Writing the run file.
    Run(RunError),
}

impl fmt::Display for SimError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::InvalidDuration { duration_s } => {
                write!(
                    f,
                    "duration must be a finite number of seconds ≥ {MIN_DURATION_S}, got {duration_s}"
                )
            }
            Self::Reference(e) => write!(f, "reference field: {e}"),
            Self::Device(e) => write!(f, "device emulation: {e}"),
            Self::Run(e) => write!(f, "{e}"),
        }
    }
}

impl std::error::Error for SimError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match self {
            Self::Run(e) => Some(e),
            _ => None,
        }
    }
}

impl From<RunError> for SimError {
    fn from(e: RunError) -> Self {
        SimError::Run(e)
    }
}

impl From<DeviceError> for SimError {
    fn from(e: DeviceError) -> Self {
        match e {
            DeviceError::Reference(e) => SimError::Reference(e.to_string()),
            e => SimError::Device(e.to_string()),
        }
    }
}

/// Truth emitted when a frame has been read.
#[derive(Clone, Debug)]
enum TruthItem {
    /// At an IMU sample.
    Imu {
        sample_ns: i64,
        q_wxyz: [f64; 4],
        euler_deg: [f64; 3],
        rate_rps: [f64; 3],
        specific_force_mps2: [f64; 3],
    },
    /// At a magnetometer sample.
    Field {
        sample_ns: i64,
        field_ned_nt: [f64; 3],
        field_body_nt: [f64; 3],
    },
    /// At a GPS epoch.
    Position {
        sample_ns: i64,
        lat_deg: f64,
        lon_deg: f64,
        height_m: f64,
        pdop: f64,
    },
}

enum Item {
    Rx(Device, Chunk<TruthItem>),
    Tx(Device, i64, Vec<u8>),
}

impl Item {
    fn t_ns(&self) -> i64 {
        match self {
            Item::Rx(_, c) => c.t_ns,
            Item::Tx(_, t, _) => *t,
        }
    }
}

/// Start of the run (ns since the Unix epoch, UTC).
pub fn start_unix_ns() -> i64 {
    let (y, m, d) = RUN_DATE;
    let midnight = unix_ns_from_civil(y, m, d, 0, 0, 0.0).unwrap_or(0);
    midnight + ((street_times::START_GPS_SOD - GPS_MINUS_UTC_S) * 1e9) as i64
}

fn ns(s: f64) -> i64 {
    (s * 1e9).round() as i64
}

fn euler_deg(q: &adsim_core::math::UnitQuaternion<f64>) -> [f64; 3] {
    let (r, p, y) = q.euler_angles();
    [
        r.to_degrees(),
        p.to_degrees(),
        y.to_degrees().rem_euclid(360.0),
    ]
}

/// Simulates a run into `out`. `progress` is called with the fraction written (0..=1).
pub fn simulate(
    options: &SimOptions,
    out: &Path,
    progress: &mut dyn FnMut(f64),
) -> Result<SimSummary, SimError> {
    let trajectory = Trajectory::for_scenario(options.scenario, options.seed);
    let duration_s = match options.duration_s {
        None => trajectory.natural_duration_s(),
        Some(d) if d.is_finite() && d >= MIN_DURATION_S => d,
        Some(d) => return Err(SimError::InvalidDuration { duration_s: d }),
    };
    let truth_source = options
        .truth
        .unwrap_or_else(|| TruthSource::for_seed(options.seed));
    let truth = Truth::with_source(options.seed, truth_source);
    let t0 = start_unix_ns();
    let imu_config = ImuConfig::default();
    let mag_config = Hmr2300Config::default();
    let world = World {
        trajectory,
        truth,
        start_unix_ns: t0,
        decimal_year: decimal_year_from_unix_ns(t0),
        duration_s,
    };

    let mut rng_mag = StdRng::seed_from_u64(options.seed ^ 0x006d_6167);
    let mut rng_imu = StdRng::seed_from_u64(options.seed ^ 0x0069_6d75);
    let mut rng_gps = StdRng::seed_from_u64(options.seed ^ 0x0067_7073);
    let mut mag = Hmr2300Physics::new(&world)?;

    let mut items: Vec<Item> = Vec::new();
    let mut frames = [0u64; 3];

    // Set-up commands, sent just before the run starts.
    let setup_t = t0 - 2_000_000_000;
    match mag_config.setup_commands() {
        Ok(list) => {
            for (k, c) in list.as_slice().iter().enumerate() {
                let bytes = c.encode().map_err(|e| SimError::Device(e.to_string()))?;
                items.push(Item::Tx(
                    Device::Mag,
                    setup_t + k as i64 * 50_000_000,
                    bytes.as_bytes().to_vec(),
                ));
            }
        }
        Err(e) => return Err(SimError::Device(e.to_string())),
    }
    for (k, c) in crate::protocol::xbow::setup_commands(imu_config.mode, true)
        .iter()
        .enumerate()
    {
        items.push(Item::Tx(
            Device::Imu,
            setup_t + k as i64 * 50_000_000,
            vec![c.byte()],
        ));
    }

    // Magnetometer: continuous 50 Hz on its own clock (+20 ppm), line sent 1 ms after sampling.
    let mut mag_frames = Vec::new();
    let period = 1.0 / MAG_RATE_HZ * (1.0 + 20e-6);
    let mut k = 0u64;
    loop {
        let t_s = 0.004 + k as f64 * period;
        if t_s >= duration_s {
            break;
        }
        let reading = mag.read(&world, t_s, &mut rng_mag)?;
        let sample_ns = t0 + ns(t_s);
        mag_frames.push(Frame {
            t_start_ns: sample_ns + 1_000_000,
            bytes: encode_ascii(&reading.sample).to_vec(),
            // The true field at 10 Hz: it changes slowly, and 50 Hz would double the file.
            payload: k.is_multiple_of(5).then(|| TruthItem::Field {
                sample_ns,
                field_ned_nt: reading.field_ned_nt.into(),
                field_body_nt: reading.field_body_nt.into(),
            }),
        });
        k += 1;
    }
    frames[0] = mag_frames.len() as u64;
    let chunks = chunk_frames(mag_frames, MAG_BAUD, &mut rng_mag);
    items.extend(chunks.into_iter().map(|c| Item::Rx(Device::Mag, c)));

    // IMU: polled with `G` at 20 Hz by the host (a little jitter); samples ~1 ms after the poll.
    let mut imu_frames = Vec::new();
    let mut imu = Imu400Physics::new(&world, &mut rng_imu)?;
    let mut k = 0u64;
    loop {
        let poll_s = 0.010 + k as f64 / IMU_RATE_HZ + rng_imu.random_range(0.0..0.002);
        if poll_s >= duration_s {
            break;
        }
        let poll_ns = t0 + ns(poll_s);
        items.push(Item::Tx(
            Device::Imu,
            poll_ns,
            vec![ImuCommand::GetPacket.byte()],
        ));
        let t_s = poll_s + POLL_TO_SAMPLE_S;
        let reading = imu.read(&world, t_s, &mut rng_imu);
        let s = reading.state;
        let packet = imu_config.to_packet(&reading.sample);
        let sample_ns = t0 + ns(t_s);
        imu_frames.push(Frame {
            t_start_ns: poll_ns + 1_000_000,
            bytes: encode_packet(&packet).to_vec(),
            payload: Some(TruthItem::Imu {
                sample_ns,
                q_wxyz: quat_to_wxyz(&s.ned_from_body),
                euler_deg: euler_deg(&s.ned_from_body),
                rate_rps: s.rate_in_body_rps.into(),
                specific_force_mps2: s.specific_force_in_body_mps2.into(),
            }),
        });
        k += 1;
    }
    frames[1] = imu_frames.len() as u64;
    let chunks = chunk_frames(imu_frames, IMU_BAUD, &mut rng_imu);
    items.extend(chunks.into_iter().map(|c| Item::Rx(Device::Imu, c)));

    // GPS: one epoch a second at whole UTC seconds, sentences starting 120 ms later.
    let mut high_pdop = 0;
    if options.gps {
        let gps = Z12Physics::new(&world, options.seed, options.scenario.bad_pdop_windows());
        let mut gps_frames = Vec::new();
        let first = (t0 as f64 / 1e9).ceil() as i64;
        let mut sec = first;
        loop {
            let t_s = (sec as f64) - t0 as f64 / 1e9;
            if t_s >= duration_s {
                break;
            }
            let reading = gps.read(&world, t_s, sec * 1_000_000_000, &mut rng_gps);
            if !reading.fix.usable {
                high_pdop += 1;
            }
            let s = reading.state;
            gps_frames.push(Frame {
                t_start_ns: sec * 1_000_000_000 + 120_000_000,
                bytes: encode_epoch(&reading.fix, OutputSet::ALL).into_bytes(),
                payload: Some(TruthItem::Position {
                    sample_ns: sec * 1_000_000_000,
                    lat_deg: s.lat_deg,
                    lon_deg: s.lon_deg,
                    height_m: s.height_m,
                    pdop: reading.pdop,
                }),
            });
            sec += 1;
        }
        frames[2] = gps_frames.len() as u64;
        let chunks = chunk_frames(gps_frames, GPS_BAUD, &mut rng_gps);
        items.extend(chunks.into_iter().map(|c| Item::Rx(Device::Gps, c)));
    }

    // One time-ordered stream, as the logger's threads would have written it.
    items.sort_by_key(Item::t_ns);

    let writer = RunWriter::create(out)?;
    let mut rec = Recorder::new(writer, imu_config, DEFAULT_PDOP_LIMIT);
    // The simulated unit streams at its configured rate, as the live logger sets it up.
    let mag_rate = mag_config.continuous.then_some(mag_config.rate_hz);
    rec.set_mag_sample_rate(mag_rate);
    let mut meta = BTreeMap::new();
    if let Some(rate) = mag_rate {
        meta.insert(MAG_RATE_METADATA_KEY.to_string(), rate.to_string());
    }
    meta.insert("source".to_string(), "adsim simulate".to_string());
    meta.insert("scenario".to_string(), options.scenario.name().to_string());
    meta.insert("seed".to_string(), options.seed.to_string());
    meta.insert("duration_s".to_string(), format!("{duration_s}"));
    meta.insert(
        "date".to_string(),
        format!("{:04}-{:02}-{:02}", RUN_DATE.0, RUN_DATE.1, RUN_DATE.2),
    );
    meta.insert("gps".to_string(), options.gps.to_string());
    meta.insert(
        "truth_calibration".to_string(),
        match truth_source {
            TruthSource::Paper => "paper (DESIGN.md Tables 1 and 2)".to_string(),
            TruthSource::Drawn => {
                "drawn from the HMR2300 / IMU400 datasheet-class spreads (see truth_calibration.json)"
                    .to_string()
            }
        },
    );
    rec.put_metadata("run", &meta)?;
    let truth = world.truth;
    let truth_json = serde_json::to_value(&truth).map_err(|e| SimError::Device(e.to_string()))?;
    rec.writer()
        .attach_json("truth_calibration.json", t0, &truth_json)?;
    let config_json = json!({
        "magnetometer": mag_config,
        "imu": imu_config,
        "imu_poll_hz": IMU_RATE_HZ,
        "gps": {"baud": GPS_BAUD, "sentences": ["GGA", "GSA", "PASHR,POS"], "period_s": 1, "pdop_limit": DEFAULT_PDOP_LIMIT},
    });
    rec.writer().attach_json("config.json", t0, &config_json)?;
    rec.writer()
        .write_truth_json("calibration", t0, &truth_json)?;

    let total = items.len().max(1);
    for (n, item) in items.into_iter().enumerate() {
        match item {
            Item::Tx(device, t, bytes) => rec.tx(device, t, &bytes)?,
            Item::Rx(device, chunk) => {
                rec.rx(device, chunk.t_ns, &chunk.bytes)?;
                for truth_item in chunk.completed {
                    write_truth(rec.writer(), chunk.t_ns, &truth_item)?;
                }
            }
        }
        if n % 20_000 == 0 {
            progress(n as f64 / total as f64);
        }
    }
    progress(1.0);
    let record = rec.finish()?;
    Ok(SimSummary {
        scenario: options.scenario,
        seed: options.seed,
        start_unix_ns: t0,
        duration_s,
        frames,
        high_pdop_fixes: high_pdop,
        record,
        truth,
    })
}

/// Rounds for the truth channels: far below any sensor's resolution, and it keeps the JSON short.
fn r(x: f64, digits: i32) -> f64 {
    let p = 10f64.powi(digits);
    (x * p).round() / p
}

fn rv<const N: usize>(v: &[f64; N], digits: i32) -> [f64; N] {
    v.map(|x| r(x, digits))
}

fn write_truth(w: &mut RunWriter, t_ns: i64, item: &TruthItem) -> Result<(), RunError> {
    match item {
        TruthItem::Imu { sample_ns, q_wxyz, euler_deg, rate_rps, specific_force_mps2 } => w.write_truth_json(
            "attitude",
            t_ns,
            &json!({"sample_time_ns": sample_ns, "quaternion_wxyz": rv(q_wxyz, 10),
                    "roll_deg": r(euler_deg[0], 6), "pitch_deg": r(euler_deg[1], 6), "heading_deg": r(euler_deg[2], 6),
                    "rate_rps": rv(rate_rps, 7), "specific_force_mps2": rv(specific_force_mps2, 6)}),
        ),
        TruthItem::Field { sample_ns, field_ned_nt, field_body_nt } => w.write_truth_json(
            "field",
            t_ns,
            &json!({"sample_time_ns": sample_ns, "field_ned_nt": rv(field_ned_nt, 3), "field_body_nt": rv(field_body_nt, 3)}),
        ),
        TruthItem::Position { sample_ns, lat_deg, lon_deg, height_m, pdop } => w.write_truth_json(
            "position",
            t_ns,
            &json!({"sample_time_ns": sample_ns, "lat_deg": r(*lat_deg, 9), "lon_deg": r(*lon_deg, 9), "height_m": r(*height_m, 4), "pdop": r(*pdop, 2)}),
        ),
    }
}
