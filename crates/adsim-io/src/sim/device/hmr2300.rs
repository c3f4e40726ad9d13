//! The HMR2300 model: what it measures (IGRF plus the local anomaly, rotated into the sensor,
//! distorted by its true calibration, plus its noise) and how it behaves on the line (power-up
//! polled, commands and replies of docs/protocols.md §1.5).

use adsim_core::calib::CalibrationParams;
use adsim_core::geomag::{Geodetic, igrf};
use adsim_core::math::Vector3;
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

use super::{DeviceError, DeviceModel, World, noise};
use crate::protocol::hmr2300::{
    AddressedCommand, Command, GLOBAL_ID, MAX_COMMAND_LEN, MagSample, OutputFormat, QueryResponse,
    Reply, ShortText, encode_ascii, encode_binary, parse_command,
};
use crate::sim::trajectory::{VehicleState, local_offset_m};

/// What the magnetometer measured at one instant, with the truth behind it.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct MagReading {
    /// The true local field (IGRF plus the anomaly), nT, NED.
    pub field_ned_nt: Vector3<f64>,
    /// The same in the body frame, nT.
    pub field_body_nt: Vector3<f64>,
    /// The unit's output.
    pub sample: MagSample,
    /// The vehicle at that instant.
    pub state: VehicleState,
}

/// The HMR2300's physics.
#[derive(Clone, Debug)]
pub struct Hmr2300Physics {
    calibration: CalibrationParams,
    noise: Normal<f64>,
    /// IGRF changes by well under a nanotesla over 10 m: it is evaluated on a ~10 m grid.
    field_cache: Option<((i64, i64), Vector3<f64>)>,
}

impl Hmr2300Physics {
    /// The unit of the world's truth.
    pub fn new(world: &World) -> Result<Hmr2300Physics, DeviceError> {
        Ok(Hmr2300Physics {
            calibration: world.truth.magnetometer.params(),
            noise: noise("magnetometer", world.truth.mag_noise_nt)?,
            field_cache: None,
        })
    }

    /// The reading at simulated time `t_s` (three noise draws from `rng`).
    pub fn read<R: Rng + ?Sized>(
        &mut self,
        world: &World,
        t_s: f64,
        rng: &mut R,
    ) -> Result<MagReading, DeviceError> {
        let s = world.trajectory.state(t_s);
        let key = (
            (s.lat_deg * 1e4).round() as i64,
            (s.lon_deg * 1e4).round() as i64,
        );
        let model = match self.field_cache {
            Some((k, f)) if k == key => f,
            _ => {
                let f = igrf(
                    &Geodetic {
                        lat_deg: s.lat_deg,
                        lon_deg: s.lon_deg,
                        height_m: s.height_m,
                    },
                    world.decimal_year,
                )
                .map_err(DeviceError::Reference)?
                .in_ned_nt;
                self.field_cache = Some((key, f));
                f
            }
        };
        let [n, e] = local_offset_m(
            world.trajectory.origin(),
            [s.lat_deg, s.lon_deg, s.height_m],
        );
        let field_ned = model + world.truth.anomaly_ned_nt(n, e);
        let field_body = s.ned_from_body.inverse() * field_ned;
        let measured = self.calibration.distort(&field_body);
        let noisy = [0, 1, 2].map(|i| measured[i] + self.noise.sample(rng));
        Ok(MagReading {
            field_ned_nt: field_ned,
            field_body_nt: field_body,
            sample: MagSample::from_field_nt(noisy),
            state: s,
        })
    }
}

/// The unit's serial number, as `*dd#` reports it.
pub const SERIAL_NUMBER: u32 = 1234;
/// The firmware version `*ddF` reports.
pub const SOFTWARE_VERSION: &str = "2.10";

/// The HMR2300 on its line. Power-up state ([HMR-DS] `*ddQ` defaults): ASCII, polled, 20
/// samples/s, S/R on, zero and averaging off, ID 00, write protection on.
#[derive(Clone, Debug)]
pub struct Hmr2300Device {
    physics: Hmr2300Physics,
    rng: StdRng,
    device_id: u8,
    format: OutputFormat,
    continuous: bool,
    rate_sps: u16,
    zero: bool,
    averaging: bool,
    set_reset: bool,
    baud: u32,
    write_enabled: bool,
    line: Vec<u8>,
    line_too_long: bool,
    next_sample_s: f64,
}

impl Hmr2300Device {
    /// The unit of the world, its noise seeded from `seed`.
    pub fn new(world: &World, seed: u64) -> Result<Hmr2300Device, DeviceError> {
        let mut d = Hmr2300Device {
            physics: Hmr2300Physics::new(world)?,
            rng: StdRng::seed_from_u64(seed ^ 0x006d_6167),
            device_id: 0,
            format: OutputFormat::Ascii,
            continuous: false,
            rate_sps: 20,
            zero: false,
            averaging: false,
            set_reset: true,
            baud: 9600,
            write_enabled: false,
            line: Vec::new(),
            line_too_long: false,
            next_sample_s: 0.0,
        };
        d.power_up();
        Ok(d)
    }

    /// The set-up the unit would report to `*ddQ`.
    pub fn query(&self) -> QueryResponse {
        QueryResponse {
            format: Some(self.format),
            continuous: Some(self.continuous),
            set_reset: Some(self.set_reset),
            zero: Some(self.zero),
            averaging: Some(self.averaging),
            re_enter: Some(true),
            device_id: Some(self.device_id),
            rate_sps: Some(self.rate_sps),
            baud: Some(self.baud),
        }
    }

    fn sample(&mut self, world: &World, t_s: f64, out: &mut Vec<u8>) -> Result<(), DeviceError> {
        let r = self.physics.read(world, t_s, &mut self.rng)?;
        match self.format {
            OutputFormat::Ascii => out.extend_from_slice(&encode_ascii(&r.sample)),
            OutputFormat::Binary => out.extend_from_slice(&encode_binary(&r.sample)),
        }
        Ok(())
    }

    fn reply(out: &mut Vec<u8>, reply: Reply) {
        out.extend_from_slice(reply.encode().as_bytes());
    }

    /// One command line (without its CR), as the unit handles it.
    fn line(
        &mut self,
        world: &World,
        now_s: f64,
        line: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), DeviceError> {
        // Another unit's address: not ours to answer, whatever follows.
        if let [b'*', a @ b'0'..=b'9', b @ b'0'..=b'9', ..] = *line {
            let id = (a - b'0') * 10 + (b - b'0');
            if id != self.device_id && id != GLOBAL_ID {
                return Ok(());
            }
        }
        match parse_command(line) {
            Ok(c) => self.command(world, now_s, c, out),
            // No command of the unit, or a value out of range (`R=55`, `ID=99`).
            Err(_) => {
                Self::reply(out, Reply::ReEnter);
                Ok(())
            }
        }
    }

    fn command(
        &mut self,
        world: &World,
        now_s: f64,
        c: AddressedCommand,
        out: &mut Vec<u8>,
    ) -> Result<(), DeviceError> {
        let command = c.command;
        if command.needs_write_enable() {
            if !self.write_enabled {
                Self::reply(out, Reply::WriteEnableOff);
                return Ok(());
            }
            self.write_enabled = false;
        }
        match command {
            Command::WriteEnable => self.write_enabled = true,
            Command::FormatAscii => self.format = OutputFormat::Ascii,
            Command::FormatBinary => self.format = OutputFormat::Binary,
            Command::SampleRate(r) => self.rate_sps = r,
            Command::Continuous => {
                self.continuous = true;
                self.next_sample_s = now_s;
            }
            Command::Poll => {
                self.continuous = false;
                return self.sample(world, now_s, out);
            }
            Command::Escape => self.continuous = false,
            Command::ReadDeviceId => Self::reply(out, Reply::DeviceId(self.device_id)),
            Command::SetDeviceId(id) => self.device_id = id,
            Command::Query => Self::reply(out, Reply::Query(self.query())),
            Command::Baud19200 => {
                self.baud = 19_200;
                Self::reply(out, Reply::Ok);
            }
            Command::Baud9600 => {
                self.baud = 9600;
                Self::reply(out, Reply::Ok);
            }
            Command::ZeroOn | Command::ZeroOff => self.zero = command == Command::ZeroOn,
            Command::AveragingOn | Command::AveragingOff => {
                self.averaging = command == Command::AveragingOn;
            }
            Command::SetResetOn | Command::SetResetOff => {
                self.set_reset = command == Command::SetResetOn;
            }
            Command::SerialNumber => Self::reply(out, Reply::SerialNumber(SERIAL_NUMBER)),
            Command::SoftwareVersion => {
                if let Some(text) = ShortText::new(SOFTWARE_VERSION) {
                    Self::reply(out, Reply::SoftwareVersion(text));
                }
            }
        }
        if let Some(reply) = command.fixed_reply() {
            Self::reply(out, reply);
        }
        Ok(())
    }

    /// The baud rate the unit was last told to use (`*99!BR=`).
    pub fn baud(&self) -> u32 {
        self.baud
    }
}

impl DeviceModel for Hmr2300Device {
    fn power_up(&mut self) {
        self.device_id = 0;
        self.format = OutputFormat::Ascii;
        self.continuous = false;
        self.rate_sps = 20;
        self.zero = false;
        self.averaging = false;
        self.set_reset = true;
        self.write_enabled = false;
        self.line.clear();
        self.line_too_long = false;
    }

    /// The unit announces its baud rate as it restarts (`BAUD= 9600`, the text it sends after
    /// `*ddRST` [HMR-DS]); the datasheet gives no other power-up text, so a unit switched on
    /// is taken to restart the same way.
    fn start_up_text(&self, out: &mut Vec<u8>) {
        Self::reply(out, Reply::Baud(self.baud));
    }

    fn receive(
        &mut self,
        world: &World,
        now_s: f64,
        bytes: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), DeviceError> {
        for &b in bytes {
            match b {
                0x1B => {
                    self.line.clear();
                    self.line_too_long = false;
                    self.line(world, now_s, &[0x1B], out)?;
                }
                b'\r' => {
                    let line = std::mem::take(&mut self.line);
                    if std::mem::take(&mut self.line_too_long) {
                        Self::reply(out, Reply::ReEnter);
                    } else if !line.is_empty() {
                        self.line(world, now_s, &line, out)?;
                    }
                }
                b'\n' => {}
                _ if self.line.len() < MAX_COMMAND_LEN => self.line.push(b),
                _ => {
                    self.line.clear();
                    self.line_too_long = true;
                }
            }
        }
        Ok(())
    }

    fn next_output_s(&self) -> Option<f64> {
        self.continuous.then_some(self.next_sample_s)
    }

    fn output(&mut self, world: &World, out: &mut Vec<u8>) -> Result<(), DeviceError> {
        let t = self.next_sample_s;
        self.next_sample_s = t + 1.0 / f64::from(self.rate_sps.max(1));
        self.sample(world, t, out)
    }
}
