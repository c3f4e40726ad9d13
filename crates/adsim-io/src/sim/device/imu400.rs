//! The IMU400 model: what it measures (the vehicle's specific force distorted by the
//! accelerometer's true calibration, its rate plus the gyro bias, each with its noise; a
//! slowly warming temperature; the counting-down time word) and how it behaves on the line
//! (power-up voltage mode and polled; the single-byte commands of docs/protocols.md §2).

use adsim_core::calib::CalibrationParams;
use adsim_core::math::Vector3;
use rand::{Rng, SeedableRng, rngs::StdRng};
use rand_distr::{Distribution, Normal};

use super::{DeviceError, DeviceModel, World, noise};
use crate::protocol::xbow::{
    Command, ImuConfig, ImuMode, ImuSample, encode_packet, encode_serial_number, encode_version,
};
use crate::sim::trajectory::VehicleState;

/// What the IMU measured at one instant, with the vehicle's true state.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ImuReading {
    /// The unit's output in SI units.
    pub sample: ImuSample,
    /// The vehicle at that instant (true attitude, rate, specific force).
    pub state: VehicleState,
}

/// The IMU400's physics.
#[derive(Clone, Debug)]
pub struct Imu400Physics {
    accel_calibration: CalibrationParams,
    gyro_bias_rps: Vector3<f64>,
    accel_noise: Normal<f64>,
    gyro_noise: Normal<f64>,
    temperature0_c: f64,
    counter: u16,
}

impl Imu400Physics {
    /// The unit of the world's truth; its start temperature and time word are drawn from `rng`
    /// (in that order).
    pub fn new<R: Rng + ?Sized>(world: &World, rng: &mut R) -> Result<Imu400Physics, DeviceError> {
        let accel_noise = noise("accelerometer", world.truth.accel_noise_mps2)?;
        let gyro_noise = noise("gyro", world.truth.gyro_noise_rps)?;
        let temperature0_c = rng.random_range(28.0..33.0);
        let counter = rng.random();
        Ok(Imu400Physics {
            accel_calibration: world.truth.accelerometer.params(),
            gyro_bias_rps: Vector3::from(world.truth.gyro_bias_rps),
            accel_noise,
            gyro_noise,
            temperature0_c,
            counter,
        })
    }

    /// The sample taken at simulated time `t_s` (six noise draws from `rng`: the three rates,
    /// then the three accelerations). The time word counts down by one per sample.
    pub fn read<R: Rng + ?Sized>(&mut self, world: &World, t_s: f64, rng: &mut R) -> ImuReading {
        let s = world.trajectory.state(t_s);
        let f_meas = self
            .accel_calibration
            .distort(&s.specific_force_in_body_mps2);
        let rate = s.rate_in_body_rps + self.gyro_bias_rps;
        self.counter = self.counter.wrapping_sub(1);
        let sample = ImuSample {
            rate_rps: [0, 1, 2].map(|i| rate[i] + self.gyro_noise.sample(rng)),
            specific_force_mps2: [0, 1, 2].map(|i| f_meas[i] + self.accel_noise.sample(rng)),
            temperature_c: self.temperature0_c + 1.5 * (t_s / world.duration_s),
            counter: self.counter,
        };
        ImuReading { sample, state: s }
    }
}

/// Streaming rate of the IMU400 in continuous mode (Hz). Not confirmed for the IMU400CD; the
/// logger polls with `G` and never uses it.
pub const CONTINUOUS_HZ: f64 = 100.0;
/// The serial number the emulated unit reports to `S`.
pub const SERIAL_NUMBER: u32 = 400_123;
/// The version text the emulated unit reports to `v`.
pub const VERSION: &[u8] = b"IMU400CD-200 emulated";
/// How long after a `G` the unit samples (s).
pub const POLL_TO_SAMPLE_S: f64 = 0.001;

/// The IMU400 on its line. Power-up state ([XB-AHRS]): voltage mode, polled.
#[derive(Clone, Debug)]
pub struct Imu400Device {
    physics: Imu400Physics,
    rng: StdRng,
    mode: ImuMode,
    continuous: bool,
    next_packet_s: f64,
    /// Simulated seconds per second of the clock the host reads (the emulator's speed).
    time_scale: f64,
}

impl Imu400Device {
    /// The unit of the world, its noise seeded from `seed`.
    pub fn new(world: &World, seed: u64) -> Result<Imu400Device, DeviceError> {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0069_6d75);
        let physics = Imu400Physics::new(world, &mut rng)?;
        Ok(Imu400Device {
            physics,
            rng,
            mode: ImuMode::Voltage,
            continuous: false,
            next_packet_s: 0.0,
            time_scale: 1.0,
        })
    }

    /// The unit in a world that runs `time_scale` simulated seconds per second of the host's
    /// clock (`adsim emulate --speed`): its rates are per host second, so that a logger
    /// integrating them over its own clock turns the body as far as the magnetometer and the
    /// accelerometer see it turn (angles do not scale, rates do). A value that is not finite
    /// and positive leaves the rates as they are.
    pub fn with_time_scale(mut self, time_scale: f64) -> Imu400Device {
        if time_scale.is_finite() && time_scale > 0.0 {
            self.time_scale = time_scale;
        }
        self
    }

    /// The mode the unit is in.
    pub fn mode(&self) -> ImuMode {
        self.mode
    }

    fn packet(&mut self, world: &World, t_s: f64, out: &mut Vec<u8>) {
        let r = self.physics.read(world, t_s, &mut self.rng);
        let mut sample = r.sample;
        sample.rate_rps = sample.rate_rps.map(|w| w * self.time_scale);
        // The packet's words in the unit's mode, with the default ranges.
        let config = ImuConfig {
            mode: self.mode,
            ..ImuConfig::default()
        };
        out.extend_from_slice(&encode_packet(&config.to_packet(&sample)));
    }
}

impl DeviceModel for Imu400Device {
    fn power_up(&mut self) {
        self.mode = ImuMode::Voltage;
        self.continuous = false;
    }

    fn receive(
        &mut self,
        world: &World,
        now_s: f64,
        bytes: &[u8],
        out: &mut Vec<u8>,
    ) -> Result<(), DeviceError> {
        for &b in bytes {
            // Bytes that are no command are ignored, as the unit does.
            let Some(command) = Command::from_byte(b) else {
                continue;
            };
            match command {
                Command::Ping => {
                    self.mode = ImuMode::Voltage;
                    self.continuous = false;
                }
                Command::Voltage => self.mode = ImuMode::Voltage,
                Command::Scaled => self.mode = ImuMode::Scaled,
                Command::Polled => self.continuous = false,
                Command::Continuous => {
                    self.continuous = true;
                    self.next_packet_s = now_s;
                }
                Command::GetPacket => {
                    self.continuous = false;
                    self.packet(world, now_s + POLL_TO_SAMPLE_S, out);
                }
                Command::SerialNumber => {
                    out.extend_from_slice(&encode_serial_number(SERIAL_NUMBER))
                }
                Command::Version => {
                    let mut buf = [0u8; 64];
                    if let Ok(n) = encode_version(VERSION, &mut buf) {
                        out.extend_from_slice(buf.get(..n).unwrap_or_default());
                    }
                }
            }
            if let Some(ack) = command.ack() {
                out.push(ack);
            }
        }
        Ok(())
    }

    fn next_output_s(&self) -> Option<f64> {
        self.continuous.then_some(self.next_packet_s)
    }

    fn output(&mut self, world: &World, out: &mut Vec<u8>) -> Result<(), DeviceError> {
        let t = self.next_packet_s;
        self.next_packet_s = t + 1.0 / CONTINUOUS_HZ;
        self.packet(world, t, out);
        Ok(())
    }
}
