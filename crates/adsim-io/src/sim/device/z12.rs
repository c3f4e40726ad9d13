//! The Z-12 model: what it reports (the vehicle's position plus an error of σ = UERE × DOP, the
//! seeded geometry with windows of PDOP ≥ 5, the velocity, the geoid height) and how it behaves
//! on the line (streams GGA, GSA and `$PASHR,POS` once a second from power-up; answers its
//! set-up commands and `$PASHQ,RID`, docs/protocols.md §3.1).

use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

use super::{DeviceError, DeviceModel, World};
use crate::protocol::z12::command::{HostCommand, Reply};
use crate::protocol::z12::fix::DEFAULT_PDOP_LIMIT;
use crate::protocol::z12::{GpsFix, Rid, encode_gga, encode_gsa, encode_pashr_pos};
use crate::sim::trajectory::VehicleState;
use crate::sim::truth::{DopSchedule, GEOID_SEPARATION_M, GPS_UERE_M};

/// Mean Earth radius (m), for turning a position error in metres into degrees.
pub const EARTH_RADIUS_M: f64 = 6_371_000.0;

/// One GPS epoch as the receiver computed it, with the truth behind it.
#[derive(Clone, Debug, PartialEq)]
pub struct Z12Reading {
    /// The receiver's fix (usable when PDOP < 5).
    pub fix: GpsFix,
    /// Its PDOP.
    pub pdop: f64,
    /// The vehicle at the epoch.
    pub state: VehicleState,
}

/// The Z-12's physics: the geometry over the run.
#[derive(Clone, Debug)]
pub struct Z12Physics {
    dops: DopSchedule,
}

impl Z12Physics {
    /// The geometry of a run of `world.duration_s` with `bad_windows` windows of PDOP ≥ 5,
    /// seeded from `seed`.
    pub fn new(world: &World, seed: u64, bad_windows: usize) -> Z12Physics {
        Z12Physics {
            dops: DopSchedule::seeded(seed, world.duration_s, bad_windows),
        }
    }

    /// The fix at simulated time `t_s`, stamped `time_unix_ns` (three draws from `rng`: the
    /// north, east and height errors).
    pub fn read<R: Rng + ?Sized>(
        &self,
        world: &World,
        t_s: f64,
        time_unix_ns: i64,
        rng: &mut R,
    ) -> Z12Reading {
        let s = world.trajectory.state(t_s);
        let (pdop, hdop, vdop, sats) = self.dops.at(t_s);
        let sigma_h = GPS_UERE_M * hdop;
        let sigma_v = GPS_UERE_M * vdop;
        let mut draw = |sigma: f64| Normal::new(0.0, sigma).map_or(0.0, |d| d.sample(rng));
        let dn = draw(sigma_h);
        let de = draw(sigma_h);
        let dh = draw(sigma_v);
        let lat = s.lat_deg + (dn / EARTH_RADIUS_M).to_degrees();
        let lon = s.lon_deg + (de / (EARTH_RADIUS_M * s.lat_deg.to_radians().cos())).to_degrees();
        let mut fix = GpsFix::at(lat, lon, s.height_m + dh, Some(time_unix_ns));
        fix.pdop = Some(pdop);
        fix.hdop = Some(hdop);
        fix.vdop = Some(vdop);
        fix.satellites = Some(sats);
        fix.velocity_ned_mps = Some(s.velocity_ned_mps.into());
        fix.geoid_separation_m = Some(GEOID_SEPARATION_M);
        fix.usable = pdop < DEFAULT_PDOP_LIMIT;
        Z12Reading {
            fix,
            pdop,
            state: s,
        }
    }
}

/// The sentences of one epoch: those of GGA, GSA and `$PASHR,POS` that are on, in that order.
pub fn encode_epoch(fix: &GpsFix, on: OutputSet) -> String {
    let mut text = String::new();
    if on.gga {
        text.push_str(&encode_gga(fix, GEOID_SEPARATION_M));
    }
    if on.gsa {
        text.push_str(&encode_gsa(fix));
    }
    if on.pos {
        text.push_str(&encode_pashr_pos(fix));
    }
    text
}

/// Which of the receiver's messages are on.
#[derive(Copy, Clone, Debug, PartialEq, Eq)]
pub struct OutputSet {
    /// `$GPGGA`.
    pub gga: bool,
    /// `$GPGSA`.
    pub gsa: bool,
    /// `$PASHR,POS`.
    pub pos: bool,
}

impl OutputSet {
    /// GGA, GSA and `$PASHR,POS`: the experiment's set-up.
    pub const ALL: OutputSet = OutputSet {
        gga: true,
        gsa: true,
        pos: true,
    };
}

/// The receiver ID the emulated unit reports to `$PASHQ,RID` (type, channel option, firmware,
/// options).
pub const RID_FIELDS: [&str; 5] = ["ZX", "01", "BQ00", "", "0F00"];

/// Longest command line the receiver buffers.
const MAX_LINE: usize = 120;

/// The Z-12 on its line: streams its epochs from power-up, GGA + GSA + `$PASHR,POS` once a
/// second from the first whole UTC second; `$PASHS,NME` turns those on and off and sets the
/// period (from the next epoch on).
#[derive(Clone, Debug)]
pub struct Z12Device {
    physics: Z12Physics,
    rng: StdRng,
    next_epoch_s: f64,
    period_half_s: u16,
    on: OutputSet,
    line: Vec<u8>,
}

impl Z12Device {
    /// The receiver of the world, its errors seeded from `seed`, with `bad_windows` windows of
    /// PDOP ≥ 5.
    pub fn new(world: &World, seed: u64, bad_windows: usize) -> Z12Device {
        // The first epoch on the next whole UTC second.
        let frac_s = (world.start_unix_ns.rem_euclid(1_000_000_000)) as f64 / 1e9;
        Z12Device {
            physics: Z12Physics::new(world, seed, bad_windows),
            rng: StdRng::seed_from_u64(seed ^ 0x0067_7073),
            next_epoch_s: 1.0 - frac_s,
            period_half_s: 2,
            on: OutputSet::ALL,
            line: Vec::new(),
        }
    }

    /// The messages on.
    pub fn output_set(&self) -> OutputSet {
        self.on
    }

    fn command(&mut self, line: &str, out: &mut Vec<u8>) {
        let reply = match HostCommand::parse(line) {
            Ok(HostCommand::Query { message, .. }) if message == "RID" => Reply::Rid(Rid {
                receiver_type: RID_FIELDS[0].to_string(),
                fields: RID_FIELDS.iter().map(|f| f.to_string()).collect(),
            }),
            Ok(HostCommand::NmeOn { message, on, .. }) => {
                match message.as_str() {
                    "GGA" => self.on.gga = on,
                    "GSA" => self.on.gsa = on,
                    "POS" => self.on.pos = on,
                    // Messages this model does not produce: accepted, nothing to send.
                    _ => {}
                }
                Reply::Ack
            }
            Ok(HostCommand::NmePeriod { half_seconds }) => {
                self.period_half_s = half_seconds;
                Reply::Ack
            }
            Ok(HostCommand::OutNmea { .. }) => Reply::Ack,
            // One-off queries of a message are not emulated.
            Ok(HostCommand::Query { .. }) => Reply::Nak,
            Err(_) if line.trim_start().starts_with("$PASH") => Reply::Nak,
            // Not a command of the receiver (NMEA from a confused host, noise): ignored.
            Err(_) => return,
        };
        out.extend_from_slice(reply.encode().as_bytes());
    }
}

impl DeviceModel for Z12Device {
    fn power_up(&mut self) {
        self.line.clear();
        self.on = OutputSet::ALL;
        self.period_half_s = 2;
    }

    fn receive(
        &mut self,
        _world: &World,
        _now_s: f64,
        bytes: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), DeviceError> {
        for &b in bytes {
            match b {
                b'\n' => {
                    let line = std::mem::take(&mut self.line);
                    self.command(&String::from_utf8_lossy(&line), out);
                }
                b'\r' => {}
                _ if self.line.len() < MAX_LINE => self.line.push(b),
                _ => self.line.clear(),
            }
        }
        Ok(())
    }

    fn next_output_s(&self) -> Option<f64> {
        Some(self.next_epoch_s)
    }

    fn output(&mut self, world: &World, out: &mut Vec<u8>) -> Result<(), DeviceError> {
        let t_s = self.next_epoch_s;
        self.next_epoch_s = t_s + f64::from(self.period_half_s) / 2.0;
        let t_ns = world.start_unix_ns + (t_s * 1e9).round() as i64;
        let r = self.physics.read(world, t_s, t_ns, &mut self.rng);
        out.extend_from_slice(encode_epoch(&r.fix, self.on).as_bytes());
        Ok(())
    }
}
