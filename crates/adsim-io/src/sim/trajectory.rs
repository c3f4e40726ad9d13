//! Vehicle motion of the simulated scenarios: a pure, seeded function of time.
//!
//! Each trajectory gives, at any time since the start of the run, the position, the attitude
//! (`ned_from_body`), the body angular rate and the body specific force. The rate is the exact
//! derivative of the attitude (central difference of the quaternion), and the specific force is
//! `R(q)ᵀ (a_ned − g_ned)` with the vehicle's acceleration `a_ned`, so the simulated sensors are
//! consistent with the attitude truth.
//!
//! Runs longer than a scenario's natural length keep moving: the street run tows the trailer
//! round again (the round trip ends at rest where and as it began), the table runs its pose
//! programme backwards, then forwards again, and so on (so a 20-minute table session is twenty
//! minutes of poses, not three minutes and then a still table). Up to the natural length the
//! motion is what it always was.

use core::f64::consts::PI;

use adsim_core::math::{UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng, rngs::StdRng};

/// The experiment's start, end and events, in GPS seconds of day (DESIGN.md, "The paper's numbers").
pub mod street_times {
    /// Start of the first leg (and of the run).
    pub const START_GPS_SOD: f64 = 51_270.0;
    /// The trailer stands at the start, facing opposite to the motion, until here.
    pub const TURN_GPS_SOD: f64 = 51_316.0;
    /// Start of the second leg (at the main gate).
    pub const LEG2_GPS_SOD: f64 = 51_538.0;
    /// Start of the third leg (the way back).
    pub const LEG3_GPS_SOD: f64 = 51_657.0;
    /// End of the run (the paper gives no end; the way back takes as long as the way out).
    pub const END_GPS_SOD: f64 = 51_900.0;
}

/// The southeast gate (start): latitude, longitude (degrees), WGS-84 height (m).
pub const SOUTHEAST_GATE: [f64; 3] = [-23.208_449_75, -45.861_381_41, 609.222];
/// The main gate (far end of the path).
pub const MAIN_GATE: [f64; 3] = [-23.211_876_49, -45.857_605_08, 613.866];

/// WGS-84 semi-major axis and first eccentricity squared.
const WGS84_A_M: f64 = 6_378_137.0;
const WGS84_E2: f64 = 6.694_379_990_14e-3;

/// The state of the vehicle at one instant.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct VehicleState {
    /// Latitude (deg), WGS-84.
    pub lat_deg: f64,
    /// Longitude (deg).
    pub lon_deg: f64,
    /// Ellipsoidal height (m).
    pub height_m: f64,
    /// Attitude: body (FRD) in NED.
    pub ned_from_body: UnitQuaternion<f64>,
    /// Body angular rate (rad/s).
    pub rate_in_body_rps: Vector3<f64>,
    /// Specific force in the body frame (m/s²), without sensor errors; gravity `g_mps2` downward.
    pub specific_force_in_body_mps2: Vector3<f64>,
    /// Speed over ground (m/s).
    pub speed_mps: f64,
    /// Velocity in NED (m/s).
    pub velocity_ned_mps: Vector3<f64>,
    /// True when the vehicle is at rest (no translation, no rotation).
    pub at_rest: bool,
}

/// Euler angles plus translation of the vehicle, before the rate and specific force are derived.
#[derive(Copy, Clone, Debug)]
struct Pose {
    roll_rad: f64,
    pitch_rad: f64,
    heading_rad: f64,
    /// North, east offsets from the start (m) and height (m).
    north_m: f64,
    east_m: f64,
    height_m: f64,
    velocity_ned_mps: Vector3<f64>,
    accel_ned_mps2: Vector3<f64>,
    /// 0 at rest, 1 at cruise speed: scales vibration.
    vibration: f64,
    at_rest: bool,
}

/// A sum of sinusoids with seeded phases: road undulation and vibration.
#[derive(Clone, Debug)]
struct Ripple {
    /// (amplitude, angular frequency per unit of the argument, phase)
    terms: Vec<(f64, f64, f64)>,
}

impl Ripple {
    fn new(rng: &mut StdRng, amplitudes: &[f64], periods: &[f64]) -> Ripple {
        let terms = amplitudes
            .iter()
            .zip(periods)
            .map(|(&a, &p)| (a, 2.0 * PI / p, rng.random_range(0.0..2.0 * PI)))
            .collect();
        Ripple { terms }
    }
    fn at(&self, x: f64) -> f64 {
        self.terms
            .iter()
            .map(|&(a, w, ph)| a * (w * x + ph).sin())
            .sum()
    }
}

/// Smooth step 0 → 1 over [0, 1] with zero end slopes: `(1 − cos πu)/2`, and its derivatives.
fn smooth_step(u: f64) -> (f64, f64, f64) {
    if u <= 0.0 {
        (0.0, 0.0, 0.0)
    } else if u >= 1.0 {
        (1.0, 0.0, 0.0)
    } else {
        (
            0.5 * (1.0 - (PI * u).cos()),
            0.5 * PI * (PI * u).sin(),
            0.5 * PI * PI * (PI * u).cos(),
        )
    }
}

/// Which scenario a trajectory follows.
#[derive(Clone, Debug)]
enum Kind {
    Street(Street),
    Table(Table),
    TableSlew(TableSlew),
    StreetDynamic(StreetDynamic),
}

/// A car driven round a block with realistic braking and cornering (`street-dynamic`): four
/// 200 m straights joined by quarter circles of 12 m radius taken at 5 m/s (2.1 m/s² lateral,
/// 24°/s of yaw), 12 m/s (43 km/h) on the straights, braking and accelerating at up to 3 m/s²,
/// and a stop of [`DYNAMIC_STOP_S`] mid-way along the first straight each lap (the run starts
/// there). The body pitches nose-down under braking and rolls out of the turns (a car's
/// suspension: [`DYNAMIC_PITCH_PER_ACCEL`], [`DYNAMIC_ROLL_PER_ACCEL`]). The accelerometer
/// sees up to 0.3 g of linear acceleration, the case for the filter's gating and its low-pass
/// in the inertial frame; the path is flat.
#[derive(Clone, Debug)]
struct StreetDynamic {
    phases: Vec<DrivePhase>,
    lap_s: f64,
}

/// One phase of a lap: the speed going smoothly from `v0` to `v1` over `duration_s` on a
/// path of constant curvature (0: straight; `1/R` turning right).
#[derive(Clone, Copy, Debug)]
struct DrivePhase {
    start_s: f64,
    duration_s: f64,
    v0: f64,
    v1: f64,
    curvature: f64,
    /// The lateral acceleration the body's roll follows at the phase's start (m/s²; see
    /// [`DYNAMIC_ROLL_TIME_CONSTANT_S`]).
    roll_accel0: f64,
    /// Heading (rad) and position (north, east, m) at the phase's start.
    heading0: f64,
    north0: f64,
    east0: f64,
}

/// Street-dynamic: straight length (m), corner radius (m), speeds (m/s) and the stop (s).
const DYNAMIC_STRAIGHT_M: f64 = 200.0;
const DYNAMIC_CORNER_R_M: f64 = 12.0;
const DYNAMIC_CRUISE_MPS: f64 = 12.0;
const DYNAMIC_CORNER_MPS: f64 = 5.0;
/// Length of the stop each lap (s).
pub const DYNAMIC_STOP_S: f64 = 8.0;
/// Laps in the scenario's natural length.
const DYNAMIC_LAPS: f64 = 3.0;
/// Body pitch per unit of longitudinal acceleration (rad per m/s²; nose down when braking),
/// about 5°/g, and roll per unit of lateral acceleration (out of the turn), about 6°/g.
pub const DYNAMIC_PITCH_PER_ACCEL: f64 = 0.009;
/// See [`DYNAMIC_PITCH_PER_ACCEL`].
pub const DYNAMIC_ROLL_PER_ACCEL: f64 = 0.011;
/// The body's roll follows the lateral acceleration through the suspension with this time
/// constant (s): the curvature steps at a corner's entry and exit, and a roll that stepped
/// with it (1.3° in no time) read as a rate spike of hundreds of °/s in the one gyro sample
/// that straddled it, an unphysical 15° turn for the filter.
pub const DYNAMIC_ROLL_TIME_CONSTANT_S: f64 = 0.3;

/// The air-bearing table slewing and spinning without pause: yaw rate up to 27°/s (a slow
/// drift plus back-and-forth slews), tilts sweeping within ±20° in roll and pitch, the total body
/// rate staying within 30°/s. The sensor head sits [`TABLE_SLEW_LEVER_ARM_M`] off the centre of
/// rotation, so the accelerometer sees centripetal and tangential acceleration: the case where a
/// gyro-aided filter beats snapshot attitude.
#[derive(Clone, Debug)]
struct TableSlew {
    initial_heading_rad: f64,
    roll_phase_rad: f64,
    pitch_phase_rad: f64,
}

/// Position of the sensor head relative to the table's centre of rotation (body FRD, m).
pub const TABLE_SLEW_LEVER_ARM_M: [f64; 3] = [0.30, -0.12, -0.10];
const SLEW_DRIFT_DPS: f64 = 5.0;
const SLEW_SWING_DPS: f64 = 22.0;
const SLEW_PERIOD_S: f64 = 40.0;
const SLEW_TILT_DEG: f64 = 20.0;

/// A simulated vehicle motion.
#[derive(Clone, Debug)]
pub struct Trajectory {
    kind: Kind,
    origin: [f64; 3],
    vib_roll: Ripple,
    vib_pitch: Ripple,
    vib_accel: [Ripple; 3],
    /// Where the sensors sit relative to the point the motion describes (body, m).
    lever_arm_m: Vector3<f64>,
}

/// The street run: towed trailer, out to the main gate and back.
#[derive(Clone, Debug)]
struct Street {
    /// Heading of the path from the southeast gate to the main gate (rad).
    path_heading_rad: f64,
    path_length_m: f64,
    /// Road gradient along the path (dh/ds).
    gradient: f64,
    cruise_mps: f64,
    pitch_ripple: Ripple,
    roll_ripple: Ripple,
    camber_rad: f64,
}

/// One pose of the air-bearing table: held still, then spun in yaw at that tilt.
#[derive(Copy, Clone, Debug)]
struct TablePose {
    roll_rad: f64,
    pitch_rad: f64,
    yaw_turn_rad: f64,
}

/// The air-bearing table: free yaw, tilts up to ±30°. Each pose is held still (a static
/// interval for the accelerometer), then the table spins in yaw at that tilt (coverage for the
/// magnetometer), then tilts smoothly to the next pose.
#[derive(Clone, Debug)]
struct Table {
    poses: Vec<TablePose>,
    initial_heading_rad: f64,
}

/// Street timing (seconds since the run start).
const TURN_S: f64 = 20.0;
const RAMP_S: f64 = 20.0;
const DRIVE_S: f64 = 194.0;
/// Lateral acceleration per unit yaw rate while the trailer is swung round nearly in place
/// (m/s per rad/s).
const TURN_SWEEP_MPS: f64 = 0.1;
/// Table: still, spin and transition durations of each pose (s).
const TABLE_STILL_S: f64 = 5.0;
const TABLE_SPIN_S: f64 = 6.0;
const TABLE_MOVE_S: f64 = 3.0;

impl Trajectory {
    /// The street run of the experiment, seeded.
    pub fn street(seed: u64) -> Trajectory {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0057_4752_4545_5400);
        let [n, e] = local_offset_m(SOUTHEAST_GATE, MAIN_GATE);
        let path_length_m = n.hypot(e);
        let gradient = (MAIN_GATE[2] - SOUTHEAST_GATE[2]) / path_length_m;
        let v_ramped = DRIVE_S - RAMP_S; // distance = v · (drive − ramp) with two half-ramps
        let street = Street {
            path_heading_rad: e.atan2(n).rem_euclid(2.0 * PI),
            path_length_m,
            gradient,
            cruise_mps: path_length_m / v_ramped,
            pitch_ripple: Ripple::new(
                &mut rng,
                &[
                    0.20_f64.to_radians(),
                    0.12_f64.to_radians(),
                    0.06_f64.to_radians(),
                ],
                &[83.0, 31.0, 11.0],
            ),
            roll_ripple: Ripple::new(
                &mut rng,
                &[0.25_f64.to_radians(), 0.10_f64.to_radians()],
                &[57.0, 17.0],
            ),
            camber_rad: 0.4_f64.to_radians(),
        };
        Self::with(Kind::Street(street), SOUTHEAST_GATE, &mut rng, 1.0)
    }

    /// The air-bearing table, seeded (poses fixed, vibration phases and start heading seeded).
    pub fn table(seed: u64) -> Trajectory {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0054_4142_4c45);
        const POSES_DEG: [(f64, f64); 12] = [
            (0.0, 0.0),
            (25.0, 0.0),
            (-25.0, 0.0),
            (0.0, 25.0),
            (0.0, -25.0),
            (20.0, 20.0),
            (-20.0, 20.0),
            (20.0, -20.0),
            (-20.0, -20.0),
            (30.0, 5.0),
            (-5.0, 30.0),
            (10.0, -30.0),
        ];
        let poses = POSES_DEG
            .iter()
            .enumerate()
            .map(|(i, &(r, p))| TablePose {
                roll_rad: r.to_radians(),
                pitch_rad: p.to_radians(),
                yaw_turn_rad: if i % 2 == 0 { 200.0_f64 } else { -160.0 }.to_radians(),
            })
            .collect();
        let table = Table {
            poses,
            initial_heading_rad: rng.random_range(0.0..2.0 * PI),
        };
        // An air bearing is smooth: a tenth of the trailer's vibration.
        Self::with(Kind::Table(table), SOUTHEAST_GATE, &mut rng, 0.1)
    }

    /// The table slewing and spinning continuously with the sensor head off the rotation axis.
    pub fn table_slew(seed: u64) -> Trajectory {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0053_4c45_5700);
        let slew = TableSlew {
            initial_heading_rad: rng.random_range(0.0..2.0 * PI),
            roll_phase_rad: rng.random_range(0.0..2.0 * PI),
            pitch_phase_rad: rng.random_range(0.0..2.0 * PI),
        };
        let mut t = Self::with(Kind::TableSlew(slew), SOUTHEAST_GATE, &mut rng, 0.1);
        t.lever_arm_m = Vector3::from(TABLE_SLEW_LEVER_ARM_M);
        t
    }

    /// A car round a block with realistic braking and cornering (see `StreetDynamic`); the
    /// seed sets the block's orientation and the vibration.
    pub fn street_dynamic(seed: u64) -> Trajectory {
        let mut rng = StdRng::seed_from_u64(seed ^ 0x0044_594e_414d_4943);
        let d = StreetDynamic::new(rng.random_range(0.0..2.0 * PI));
        Self::with(Kind::StreetDynamic(d), SOUTHEAST_GATE, &mut rng, 1.0)
    }

    /// The trajectory of a scenario.
    pub fn for_scenario(scenario: crate::sim::Scenario, seed: u64) -> Trajectory {
        use crate::sim::Scenario;
        match scenario {
            Scenario::Street => Trajectory::street(seed),
            Scenario::Table => Trajectory::table(seed),
            Scenario::TableSlew => Trajectory::table_slew(seed),
            Scenario::StreetDynamic => Trajectory::street_dynamic(seed),
        }
    }

    fn with(kind: Kind, origin: [f64; 3], rng: &mut StdRng, vib: f64) -> Trajectory {
        let deg = |x: f64| (x * vib).to_radians();
        Trajectory {
            kind,
            origin,
            vib_roll: Ripple::new(rng, &[deg(0.04), deg(0.02)], &[1.0 / 4.3, 1.0 / 9.1]),
            vib_pitch: Ripple::new(rng, &[deg(0.05), deg(0.02)], &[1.0 / 3.7, 1.0 / 7.9]),
            vib_accel: [
                Ripple::new(rng, &[0.04 * vib, 0.02 * vib], &[1.0 / 5.3, 1.0 / 11.7]),
                Ripple::new(rng, &[0.05 * vib, 0.02 * vib], &[1.0 / 6.1, 1.0 / 13.3]),
                Ripple::new(rng, &[0.12 * vib, 0.05 * vib], &[1.0 / 8.3, 1.0 / 14.9]),
            ],
            lever_arm_m: Vector3::zeros(),
        }
    }

    /// The scenario's natural length (s).
    pub fn natural_duration_s(&self) -> f64 {
        match &self.kind {
            Kind::Street(_) => street_times::END_GPS_SOD - street_times::START_GPS_SOD,
            Kind::Table(t) => t.poses.len() as f64 * (TABLE_STILL_S + TABLE_SPIN_S + TABLE_MOVE_S),
            Kind::TableSlew(_) => 300.0,
            Kind::StreetDynamic(d) => DYNAMIC_LAPS * d.lap_s,
        }
    }

    /// The start position (lat, lon in degrees, height in m).
    pub fn origin(&self) -> [f64; 3] {
        self.origin
    }

    /// The state at `t_s` seconds after the start of the run.
    pub fn state(&self, t_s: f64) -> VehicleState {
        const H_S: f64 = 1e-3;
        let pose = self.pose(t_s);
        let q = self.attitude(&pose, t_s);
        let q_before = self.attitude(&self.pose(t_s - H_S), t_s - H_S);
        let q_after = self.attitude(&self.pose(t_s + H_S), t_s + H_S);
        // q(t+h) = q(t−h) ⊗ exp(ω·2h/2): ω in the body frame.
        let rate_in_body_rps = (q_before.inverse() * q_after).scaled_axis() / (2.0 * H_S);
        let v = pose.vibration;
        let vib = Vector3::new(
            v * self.vib_accel[0].at(t_s),
            v * self.vib_accel[1].at(t_s),
            v * self.vib_accel[2].at(t_s),
        );
        let (lat_deg, lon_deg) = geodetic_from_offset(self.origin, pose.north_m, pose.east_m);
        let g = gravity_mps2(lat_deg, pose.height_m);
        let f_ned = pose.accel_ned_mps2 - Vector3::new(0.0, 0.0, g);
        let mut specific_force_in_body_mps2 = q.inverse() * f_ned + vib;
        if self.lever_arm_m != Vector3::zeros() {
            // The sensor head off the rotation centre: + α × r + ω × (ω × r), with the angular
            // acceleration α from the rates half a step either side.
            let q_2before = self.attitude(&self.pose(t_s - 2.0 * H_S), t_s - 2.0 * H_S);
            let q_2after = self.attitude(&self.pose(t_s + 2.0 * H_S), t_s + 2.0 * H_S);
            let w_before = (q_2before.inverse() * q).scaled_axis() / (2.0 * H_S);
            let w_after = (q.inverse() * q_2after).scaled_axis() / (2.0 * H_S);
            let alpha = (w_after - w_before) / (2.0 * H_S);
            let r = self.lever_arm_m;
            let w = rate_in_body_rps;
            specific_force_in_body_mps2 += alpha.cross(&r) + w.cross(&w.cross(&r));
        }
        VehicleState {
            lat_deg,
            lon_deg,
            height_m: pose.height_m,
            ned_from_body: q,
            rate_in_body_rps,
            specific_force_in_body_mps2,
            speed_mps: pose.velocity_ned_mps.xy().norm(),
            velocity_ned_mps: pose.velocity_ned_mps,
            at_rest: pose.at_rest,
        }
    }

    fn attitude(&self, pose: &Pose, t_s: f64) -> UnitQuaternion<f64> {
        let v = pose.vibration;
        let roll = pose.roll_rad + v * self.vib_roll.at(t_s);
        let pitch = pose.pitch_rad + v * self.vib_pitch.at(t_s);
        euler_321(roll, pitch, pose.heading_rad)
    }

    fn pose(&self, t_s: f64) -> Pose {
        match &self.kind {
            Kind::Street(s) => s.pose(t_s, self.origin[2]),
            Kind::Table(t) => t.pose(t_s, self.origin[2]),
            Kind::TableSlew(t) => t.pose(t_s, self.origin[2]),
            Kind::StreetDynamic(d) => d.pose(t_s, self.origin[2]),
        }
    }
}

impl Street {
    /// Heading (rad) and yaw rate at `t_s`, and whether the trailer is being turned.
    fn heading(&self, t_s: f64) -> (f64, f64, f64) {
        use street_times::*;
        let back = (self.path_heading_rad + PI).rem_euclid(2.0 * PI);
        let turn1 = TURN_GPS_SOD - START_GPS_SOD;
        let turn2 = LEG2_GPS_SOD - START_GPS_SOD + 52.0;
        // Both turns clockwise (+180°): together they sweep the whole circle.
        let (s1, d1, dd1) = smooth_step((t_s - turn1) / TURN_S);
        let (s2, d2, dd2) = smooth_step((t_s - turn2) / TURN_S);
        let heading = back + PI * (s1 + s2);
        (
            heading.rem_euclid(2.0 * PI),
            PI * (d1 + d2) / TURN_S,
            PI * (dd1 + dd2) / (TURN_S * TURN_S),
        )
    }

    /// Distance along the path from the southeast gate, speed along the path (signed), and
    /// acceleration along the path.
    fn along(&self, t_s: f64) -> (f64, f64, f64) {
        use street_times::*;
        let out_start = TURN_GPS_SOD - START_GPS_SOD + TURN_S;
        let back_start = LEG3_GPS_SOD - START_GPS_SOD;
        let (d_out, v_out, a_out) = self.drive(t_s - out_start);
        let (d_back, v_back, a_back) = self.drive(t_s - back_start);
        (d_out - d_back, v_out - v_back, a_out - a_back)
    }

    /// A drive of `DRIVE_S` seconds starting at 0: smooth ramps up and down, cruise between.
    fn drive(&self, u_s: f64) -> (f64, f64, f64) {
        let v = self.cruise_mps;
        if u_s <= 0.0 {
            return (0.0, 0.0, 0.0);
        }
        if u_s >= DRIVE_S {
            return (self.path_length_m, 0.0, 0.0);
        }
        // Speed profile: v·step(u/R) − v·step((u − (D − R))/R); its integral in closed form.
        let ramp_dist = |x: f64| -> f64 {
            // ∫0^x step(τ/R) dτ
            if x <= 0.0 {
                0.0
            } else if x >= RAMP_S {
                x - RAMP_S / 2.0
            } else {
                0.5 * (x - RAMP_S / PI * (PI * x / RAMP_S).sin())
            }
        };
        let (s_up, ds_up, _) = smooth_step(u_s / RAMP_S);
        let (s_dn, ds_dn, _) = smooth_step((u_s - (DRIVE_S - RAMP_S)) / RAMP_S);
        let speed = v * (s_up - s_dn);
        let accel = v * (ds_up - ds_dn) / RAMP_S;
        let dist = v * (ramp_dist(u_s) - ramp_dist(u_s - (DRIVE_S - RAMP_S)));
        (dist.min(self.path_length_m), speed, accel)
    }

    fn pose(&self, t_s: f64, start_height_m: f64) -> Pose {
        // The round trip ends where and as it began (at rest at the southeast gate, facing
        // away from the path): a longer run tows the trailer round again.
        let round_trip = street_times::END_GPS_SOD - street_times::START_GPS_SOD;
        let t_s = t_s.rem_euclid(round_trip);
        let (heading, yaw_rate, _) = self.heading(t_s);
        let (s, v, a) = self.along(t_s);
        let (sp, cp) = self.path_heading_rad.sin_cos();
        let dir = Vector3::new(cp, sp, 0.0);
        let rel = heading - self.path_heading_rad;
        // Facing the main gate: +1; facing back: −1 (smoothly through the turns).
        let facing = rel.cos();
        let pitch = (self.gradient * facing).atan() + facing * self.pitch_ripple.at(s);
        let roll = self.gradient * rel.sin() + self.camber_rad + self.roll_ripple.at(s);
        let height_m = start_height_m + self.gradient * s;
        let mut velocity = dir * v;
        velocity.z = -self.gradient * v;
        // Along-path acceleration, plus the sideways push while the trailer is swung round.
        let (sh, ch) = heading.sin_cos();
        let right = Vector3::new(-sh, ch, 0.0);
        let mut accel = dir * a + right * (TURN_SWEEP_MPS * yaw_rate);
        accel.z = -self.gradient * a;
        let moving = v.abs() / self.cruise_mps;
        let turning = (yaw_rate / (PI / 2.0 * PI / TURN_S)).abs();
        Pose {
            roll_rad: roll,
            pitch_rad: pitch,
            heading_rad: heading,
            north_m: s * cp,
            east_m: s * sp,
            height_m,
            velocity_ned_mps: velocity,
            accel_ned_mps2: accel,
            vibration: moving.max(0.3 * turning),
            at_rest: v == 0.0 && yaw_rate == 0.0,
        }
    }
}

impl Table {
    /// The pose of slot `j` (one still + spin + move period each): the programme forwards, then
    /// backwards, and so on, so a run longer than the programme keeps moving through the same
    /// poses without a jump (slots 11 and 12 are the same pose).
    fn slot_pose(&self, j: usize) -> TablePose {
        let n = self.poses.len().max(1);
        let (cycle, i) = (j / n, j % n);
        let k = if cycle.is_multiple_of(2) {
            i
        } else {
            n - 1 - i
        };
        self.poses.get(k).copied().unwrap_or(TablePose {
            roll_rad: 0.0,
            pitch_rad: 0.0,
            yaw_turn_rad: 0.0,
        })
    }

    /// The yaw turned in slots 0..j.
    fn turned_before(&self, j: usize) -> f64 {
        let n = self.poses.len().max(1);
        let per_cycle: f64 = self.poses.iter().map(|p| p.yaw_turn_rad).sum();
        let partial: f64 = (j - j % n..j).map(|s| self.slot_pose(s).yaw_turn_rad).sum();
        (j / n) as f64 * per_cycle + partial
    }

    fn pose(&self, t_s: f64, height_m: f64) -> Pose {
        let period = TABLE_STILL_S + TABLE_SPIN_S + TABLE_MOVE_S;
        let k = (t_s / period).floor().max(0.0) as usize;
        let u = t_s - k as f64 * period;
        let here = self.slot_pose(k);
        let next = self.slot_pose(k + 1);
        let (w, _, _) = smooth_step((u - TABLE_STILL_S - TABLE_SPIN_S) / TABLE_MOVE_S);
        let roll = here.roll_rad + w * (next.roll_rad - here.roll_rad);
        let pitch = here.pitch_rad + w * (next.pitch_rad - here.pitch_rad);
        // Yaw: the turns of the earlier slots, plus this slot's turn, smoothly, while spinning.
        let done = self.turned_before(k);
        let (spun, _, _) = smooth_step((u - TABLE_STILL_S) / TABLE_SPIN_S);
        let still = u < TABLE_STILL_S;
        Pose {
            roll_rad: roll,
            pitch_rad: pitch,
            heading_rad: (self.initial_heading_rad + done + spun * here.yaw_turn_rad)
                .rem_euclid(2.0 * PI),
            north_m: 0.0,
            east_m: 0.0,
            height_m,
            velocity_ned_mps: Vector3::zeros(),
            accel_ned_mps2: Vector3::zeros(),
            vibration: if still { 0.0 } else { 1.0 },
            at_rest: still,
        }
    }
}

impl TableSlew {
    fn pose(&self, t_s: f64, height_m: f64) -> Pose {
        let w = 2.0 * PI / SLEW_PERIOD_S;
        let swing = SLEW_SWING_DPS.to_radians() / w;
        let heading = self.initial_heading_rad
            + SLEW_DRIFT_DPS.to_radians() * t_s
            + swing * (1.0 - (w * t_s).cos());
        let tilt = SLEW_TILT_DEG.to_radians();
        Pose {
            roll_rad: tilt * (2.0 * PI * t_s / 53.0 + self.roll_phase_rad).sin(),
            pitch_rad: tilt * (2.0 * PI * t_s / 71.0 + self.pitch_phase_rad).sin(),
            heading_rad: heading.rem_euclid(2.0 * PI),
            north_m: 0.0,
            east_m: 0.0,
            height_m,
            velocity_ned_mps: Vector3::zeros(),
            accel_ned_mps2: Vector3::zeros(),
            vibration: 1.0,
            at_rest: false,
        }
    }
}

/// Distance covered over `u` (s) of a smooth speed change `v0 → v1` lasting `duration` (s):
/// `∫ v0 + (v1 − v0)·step(τ/T) dτ`, with `step` = [`smooth_step`].
fn smooth_distance(v0: f64, v1: f64, duration: f64, u: f64) -> f64 {
    let u = u.clamp(0.0, duration);
    let ramp = if duration > 0.0 {
        0.5 * (u - duration / PI * (PI * u / duration).sin())
    } else {
        0.0
    };
    v0 * u + (v1 - v0) * ramp
}

impl StreetDynamic {
    fn new(initial_heading_rad: f64) -> StreetDynamic {
        let (vc, vk) = (DYNAMIC_CRUISE_MPS, DYNAMIC_CORNER_MPS);
        // speed changes at a peak of about 3 m/s² (smooth_step's peak is Δv·π/2T)
        let change_s = |dv: f64| (dv.abs() * PI / (2.0 * 3.0)).max(0.5);
        let dist = |v0: f64, v1: f64| 0.5 * (v0 + v1) * change_s(v1 - v0);
        let corner_s = PI / 2.0 * DYNAMIC_CORNER_R_M / vk;
        // (duration, v0, v1, curvature)
        let mut plan: Vec<(f64, f64, f64, f64)> = Vec::new();
        let straight = |plan: &mut Vec<(f64, f64, f64, f64)>, len: f64, va: f64, vb: f64| {
            let cruise_m = len - dist(va, vc) - dist(vc, vb);
            plan.push((change_s(vc - va), va, vc, 0.0));
            plan.push((cruise_m.max(0.0) / vc, vc, vc, 0.0));
            plan.push((change_s(vb - vc), vc, vb, 0.0));
        };
        let half = DYNAMIC_STRAIGHT_M / 2.0;
        plan.push((DYNAMIC_STOP_S, 0.0, 0.0, 0.0));
        straight(&mut plan, half, 0.0, vk);
        plan.push((corner_s, vk, vk, 1.0 / DYNAMIC_CORNER_R_M));
        for _ in 0..3 {
            straight(&mut plan, DYNAMIC_STRAIGHT_M, vk, vk);
            plan.push((corner_s, vk, vk, 1.0 / DYNAMIC_CORNER_R_M));
        }
        straight(&mut plan, half, vk, 0.0);
        let mut phases = Vec::with_capacity(plan.len());
        let (mut t, mut heading, mut north, mut east) = (0.0, initial_heading_rad, 0.0, 0.0);
        let mut roll_accel = 0.0;
        for (duration_s, v0, v1, curvature) in plan {
            let p = DrivePhase {
                start_s: t,
                duration_s,
                v0,
                v1,
                curvature,
                roll_accel0: roll_accel,
                heading0: heading,
                north0: north,
                east0: east,
            };
            let (n, e, h) = p.position(duration_s);
            (north, east, heading) = (n, e, h);
            roll_accel = p.roll_accel(duration_s);
            t += duration_s;
            phases.push(p);
        }
        StreetDynamic { phases, lap_s: t }
    }

    fn pose(&self, t_s: f64, height_m: f64) -> Pose {
        let t = t_s.rem_euclid(self.lap_s);
        let i = self
            .phases
            .partition_point(|p| p.start_s <= t)
            .saturating_sub(1);
        let Some(p) = self.phases.get(i) else {
            return TableSlew::still(height_m);
        };
        let u = t - p.start_s;
        let (north_m, east_m, heading) = p.position(u);
        let (step, dstep, _) = smooth_step(u / p.duration_s);
        let v = p.v0 + (p.v1 - p.v0) * step;
        let a_t = (p.v1 - p.v0) * dstep / p.duration_s;
        let a_lat = v * v * p.curvature;
        let (sh, ch) = heading.sin_cos();
        let forward = Vector3::new(ch, sh, 0.0);
        let right = Vector3::new(-sh, ch, 0.0);
        Pose {
            roll_rad: -DYNAMIC_ROLL_PER_ACCEL * p.roll_accel(u),
            pitch_rad: DYNAMIC_PITCH_PER_ACCEL * a_t,
            heading_rad: heading.rem_euclid(2.0 * PI),
            north_m,
            east_m,
            height_m,
            velocity_ned_mps: forward * v,
            accel_ned_mps2: forward * a_t + right * a_lat,
            vibration: v / DYNAMIC_CRUISE_MPS,
            at_rest: v == 0.0,
        }
    }
}

impl DrivePhase {
    /// The lateral acceleration the roll follows `u` seconds into the phase: the phase's own
    /// (constant: speed changes only on straights) reached through the suspension's lag.
    fn roll_accel(&self, u: f64) -> f64 {
        let a = self.v0 * self.v0 * self.curvature;
        a + (self.roll_accel0 - a) * (-u.max(0.0) / DYNAMIC_ROLL_TIME_CONSTANT_S).exp()
    }

    /// North, east (m) and heading (rad) `u` seconds into the phase.
    fn position(&self, u: f64) -> (f64, f64, f64) {
        let s = smooth_distance(self.v0, self.v1, self.duration_s, u);
        let (sh0, ch0) = self.heading0.sin_cos();
        if self.curvature == 0.0 {
            return (self.north0 + s * ch0, self.east0 + s * sh0, self.heading0);
        }
        let heading = self.heading0 + self.curvature * s;
        let (sh, ch) = heading.sin_cos();
        (
            self.north0 + (sh - sh0) / self.curvature,
            self.east0 + (ch0 - ch) / self.curvature,
            heading,
        )
    }
}

impl TableSlew {
    /// A pose at rest at the origin (a fallback that cannot occur: a lap has phases).
    fn still(height_m: f64) -> Pose {
        Pose {
            roll_rad: 0.0,
            pitch_rad: 0.0,
            heading_rad: 0.0,
            north_m: 0.0,
            east_m: 0.0,
            height_m,
            velocity_ned_mps: Vector3::zeros(),
            accel_ned_mps2: Vector3::zeros(),
            vibration: 0.0,
            at_rest: true,
        }
    }
}

/// `R = Rz(heading)·Ry(pitch)·Rx(roll)` as a unit quaternion (w ≥ 0).
pub fn euler_321(roll_rad: f64, pitch_rad: f64, heading_rad: f64) -> UnitQuaternion<f64> {
    let q = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), heading_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch_rad)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll_rad);
    if q.w < 0.0 {
        UnitQuaternion::new_unchecked(-q.into_inner())
    } else {
        q
    }
}

/// Radii of curvature (meridian, prime vertical) at a latitude.
fn radii_m(lat_deg: f64) -> (f64, f64) {
    let s = lat_deg.to_radians().sin();
    let w = (1.0 - WGS84_E2 * s * s).sqrt();
    (WGS84_A_M * (1.0 - WGS84_E2) / (w * w * w), WGS84_A_M / w)
}

/// North and east offsets (m) of `to` from `from` (both lat, lon in degrees), locally flat.
pub fn local_offset_m(from: [f64; 3], to: [f64; 3]) -> [f64; 2] {
    let (rm, rn) = radii_m(from[0]);
    let n = (to[0] - from[0]).to_radians() * (rm + from[2]);
    let e = (to[1] - from[1]).to_radians() * (rn + from[2]) * from[0].to_radians().cos();
    [n, e]
}

fn geodetic_from_offset(origin: [f64; 3], north_m: f64, east_m: f64) -> (f64, f64) {
    let (rm, rn) = radii_m(origin[0]);
    let lat = origin[0] + (north_m / (rm + origin[2])).to_degrees();
    let lon = origin[1] + (east_m / ((rn + origin[2]) * origin[0].to_radians().cos())).to_degrees();
    (lat, lon)
}

/// WGS-84 normal gravity (Somigliana with the second-order height term), for the trajectory's
/// own specific force. The references of the aligner use `adsim_core::geomag`'s; the two must
/// agree (tested there).
pub fn gravity_mps2(lat_deg: f64, height_m: f64) -> f64 {
    const GE: f64 = 9.780_325_335_9;
    const K: f64 = 1.931_852_652_41e-3;
    const F: f64 = 1.0 / 298.257_223_563;
    const M: f64 = 0.003_449_786_506_84;
    let s2 = lat_deg.to_radians().sin().powi(2);
    let g0 = GE * (1.0 + K * s2) / (1.0 - WGS84_E2 * s2).sqrt();
    g0 * (1.0 - 2.0 / WGS84_A_M * (1.0 + F + M - 2.0 * F * s2) * height_m
        + 3.0 / (WGS84_A_M * WGS84_A_M) * height_m * height_m)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    fn euler_of(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
        let (r, p, y) = q.euler_angles();
        (r, p, y.rem_euclid(2.0 * PI))
    }

    #[test]
    fn street_path_is_the_papers_542_m() {
        let [n, e] = local_offset_m(SOUTHEAST_GATE, MAIN_GATE);
        let d = n.hypot(e);
        assert!((d - 542.0).abs() < 2.0, "{d}");
    }

    #[test]
    fn street_stands_facing_back_then_turns_and_reaches_the_main_gate() {
        let tr = Trajectory::street(1);
        let Kind::Street(st) = &tr.kind else { panic!() };
        let s0 = tr.state(10.0);
        assert!(s0.at_rest);
        let (_, _, h0) = euler_of(&s0.ned_from_body);
        let diff = (h0 - st.path_heading_rad - PI).rem_euclid(2.0 * PI);
        assert!(
            !(0.01..=2.0 * PI - 0.01).contains(&diff),
            "{h0} {}",
            st.path_heading_rad
        );
        // After the turn it faces the main gate and moves towards it.
        let s1 = tr.state(120.0);
        let (_, p1, h1) = euler_of(&s1.ned_from_body);
        assert!((h1 - st.path_heading_rad).abs() < 0.01);
        assert!(s1.speed_mps > 2.0 && s1.speed_mps < 4.0);
        assert!(p1 > 0.0, "climbing towards the main gate: pitch {p1}");
        // At the main gate at the start of leg 2, at rest.
        let s2 = tr.state(street_times::LEG2_GPS_SOD - street_times::START_GPS_SOD + 1.0);
        let [n, e] = local_offset_m(SOUTHEAST_GATE, [s2.lat_deg, s2.lon_deg, 0.0]);
        let [nb, eb] = local_offset_m(SOUTHEAST_GATE, MAIN_GATE);
        assert!((n - nb).hypot(e - eb) < 0.5, "{n} {e}");
        assert!((s2.height_m - MAIN_GATE[2]).abs() < 0.05);
        // Back at the southeast gate at the end.
        let s3 = tr.state(tr.natural_duration_s() - 1.0);
        let [n, e] = local_offset_m(SOUTHEAST_GATE, [s3.lat_deg, s3.lon_deg, 0.0]);
        assert!(n.hypot(e) < 0.5);
        assert!(s3.at_rest);
    }

    #[test]
    fn rate_and_specific_force_are_consistent_with_the_attitude() {
        let tr = Trajectory::street(3);
        for &t in &[5.0, 56.0, 120.0, 300.0, 330.0] {
            let s = tr.state(t);
            // Integrate the body rate over a short step and compare with the attitude there.
            let dt = 0.002;
            let mid = tr.state(t + dt / 2.0).rate_in_body_rps;
            let q_pred = s.ned_from_body * UnitQuaternion::from_scaled_axis(mid * dt);
            let q_next = tr.state(t + dt).ned_from_body;
            assert!(
                q_pred.angle_to(&q_next) < 1e-7,
                "t {t}: {}",
                q_pred.angle_to(&q_next)
            );
            // At rest, |f| = g and f points up in NED.
            if s.at_rest {
                let f_ned = s.ned_from_body * s.specific_force_in_body_mps2;
                let g = gravity_mps2(s.lat_deg, s.height_m);
                assert!((f_ned - Vector3::new(0.0, 0.0, -g)).norm() < 1e-9);
            }
        }
    }

    #[test]
    fn table_tilts_within_30_degrees_and_spins_in_yaw() {
        let tr = Trajectory::table(2);
        let mut yaw_cover = [false; 12];
        let mut t = 0.0;
        while t < tr.natural_duration_s() {
            let s = tr.state(t);
            let (r, p, y) = euler_of(&s.ned_from_body);
            assert!(r.abs() <= 30.5_f64.to_radians() && p.abs() <= 30.5_f64.to_radians());
            yaw_cover[(y / (PI / 6.0)) as usize % 12] = true;
            t += 0.5;
        }
        assert!(yaw_cover.iter().all(|&c| c));
    }

    #[test]
    fn runs_longer_than_the_programme_keep_moving_without_a_jump() {
        for tr in [Trajectory::table(4), Trajectory::street(4)] {
            let natural = tr.natural_duration_s();
            let (mut moving_after, mut t) = (0, 0.0);
            let mut prev = tr.state(0.0);
            while t < 3.2 * natural {
                t += 0.05;
                let s = tr.state(t);
                // Below 80°/s everywhere (the table spins at up to 52°/s): no jump at the end of
                // a programme or a round trip.
                let step = prev.ned_from_body.angle_to(&s.ned_from_body);
                assert!(step < 4.0_f64.to_radians(), "t {t}: {step} rad in 50 ms");
                let [n0, e0] = local_offset_m(tr.origin(), [prev.lat_deg, prev.lon_deg, 0.0]);
                let [n1, e1] = local_offset_m(tr.origin(), [s.lat_deg, s.lon_deg, 0.0]);
                assert!((n1 - n0).hypot(e1 - e0) < 0.5, "t {t}: position jump");
                if t > natural && s.rate_in_body_rps.norm() > 0.1 {
                    moving_after += 1;
                }
                prev = s;
            }
            assert!(
                moving_after > 200,
                "{moving_after} moving samples after the programme"
            );
        }
    }

    #[test]
    fn table_slew_turns_at_up_to_30_deg_per_s_and_its_accelerometer_sees_the_lever_arm() {
        let tr = Trajectory::table_slew(5);
        let (mut max_rate, mut max_tilt, mut max_lever) = (0.0_f64, 0.0_f64, 0.0_f64);
        let mut t = 0.0;
        while t < tr.natural_duration_s() {
            let s = tr.state(t);
            max_rate = max_rate.max(s.rate_in_body_rps.norm().to_degrees());
            let (r, p, _) = euler_of(&s.ned_from_body);
            max_tilt = max_tilt.max(r.abs().max(p.abs()).to_degrees());
            // What a sensor at the centre would read: gravity alone (the centre does not move).
            let g = gravity_mps2(s.lat_deg, s.height_m);
            let centre = s.ned_from_body.inverse() * Vector3::new(0.0, 0.0, -g);
            let vib = 0.05 * 0.1 * 4.0; // bound of the table's accelerometer ripple
            let lever = (s.specific_force_in_body_mps2 - centre).norm();
            max_lever = max_lever.max(lever - vib);
            // Never more than the lever arm can explain: |α×r + ω×(ω×r)| at these rates, with
            // |α| below 0.35 rad/s² (the slews' 0.06 plus the bearing's 4–9 Hz tremor's ~0.3).
            let w = s.rate_in_body_rps.norm();
            let r = Vector3::from(TABLE_SLEW_LEVER_ARM_M).norm();
            assert!(lever <= (w * w + 0.35) * r + vib, "t {t}: {lever}");
            t += 0.25;
        }
        assert!((25.0..=30.5).contains(&max_rate), "max rate {max_rate}°/s");
        assert!(max_tilt <= 20.5, "tilt {max_tilt}°");
        // At ~27°/s, ω²r ≈ 0.07 m/s² (7 mg): well above the accelerometer noise.
        assert!(max_lever > 0.04, "lever-arm acceleration {max_lever} m/s²");
    }

    #[test]
    fn table_slew_rates_integrate_to_its_attitude() {
        let tr = Trajectory::table_slew(2);
        for &t in &[3.0, 17.5, 41.0, 120.0, 299.0] {
            let s = tr.state(t);
            let dt = 0.002;
            let mid = tr.state(t + dt / 2.0).rate_in_body_rps;
            let q_pred = s.ned_from_body * UnitQuaternion::from_scaled_axis(mid * dt);
            let q_next = tr.state(t + dt).ned_from_body;
            assert!(q_pred.angle_to(&q_next) < 1e-7, "t {t}");
        }
    }

    #[test]
    fn gravity_matches_wgs84_reference_values() {
        // WGS-84 normal gravity on the ellipsoid: 9.7803253359 at the equator, 9.8321849378 at the poles.
        assert!((gravity_mps2(0.0, 0.0) - 9.780_325_335_9).abs() < 1e-9);
        assert!((gravity_mps2(90.0, 0.0) - 9.832_184_937_8).abs() < 1e-8);
    }

    #[test]
    fn street_dynamic_brakes_corners_and_closes_its_lap() {
        let tr = Trajectory::street_dynamic(5);
        let Kind::StreetDynamic(d) = &tr.kind else {
            panic!("not street-dynamic")
        };
        // the lap closes: back at the stop, at rest, facing as it started
        let (n, e, h) = d.phases.last().map(|p| p.position(p.duration_s)).unwrap();
        let h0 = d.phases[0].heading0;
        assert!(n.hypot(e) < 1e-6, "lap ends {n} m, {e} m from its start");
        assert!(((h - h0) - 2.0 * PI).abs() < 1e-9);
        assert!(tr.state(1.0).at_rest && tr.state(d.lap_s + 1.0).at_rest);
        let (mut max_long, mut max_lat, mut max_rate, mut max_speed) =
            (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        let mut t = 0.0;
        let mut last = tr.state(0.0);
        while t < tr.natural_duration_s() {
            t += 0.05;
            let s = tr.state(t);
            let p = d.pose(t, 0.0);
            let fwd = Vector3::new(p.heading_rad.cos(), p.heading_rad.sin(), 0.0);
            max_long = max_long.max(p.accel_ned_mps2.dot(&fwd).abs());
            max_lat = max_lat.max((p.accel_ned_mps2 - fwd * p.accel_ned_mps2.dot(&fwd)).norm());
            max_rate = max_rate.max(s.rate_in_body_rps.z.abs());
            max_speed = max_speed.max(s.speed_mps);
            // continuous motion (no jumps between phases or laps)
            assert!(
                (s.speed_mps - last.speed_mps).abs() < 0.2,
                "speed jumps at {t}"
            );
            assert!(
                last.ned_from_body.angle_to(&s.ned_from_body) < 0.05,
                "attitude jumps at {t}"
            );
            last = s;
        }
        assert!(
            (max_long - 3.0).abs() < 0.05,
            "longitudinal {max_long} m/s²"
        );
        assert!(
            (max_lat - 25.0 / 12.0).abs() < 0.05,
            "lateral {max_lat} m/s²"
        );
        assert!(
            (max_rate - 5.0 / 12.0).abs() < 0.03,
            "yaw rate {max_rate} rad/s"
        );
        // no rate spike where a corner begins or ends: the roll follows the curvature's step
        // through the suspension (a gyro sample straddling a stepped roll read 300 °/s)
        for p in &d.phases {
            for dt in [-5e-4, 0.0, 5e-4] {
                let w = tr.state(p.start_s + dt).rate_in_body_rps;
                assert!(
                    w.x.abs() < 0.2,
                    "roll rate {} rad/s at {}",
                    w.x,
                    p.start_s + dt
                );
            }
        }
        assert!((max_speed - 12.0).abs() < 0.2, "speed {max_speed} m/s");
        // the accelerometer sees the braking: |f| departs from g by up to 0.3 g
        let dev = (0..2000)
            .map(|k| {
                let s = tr.state(k as f64 * 0.1);
                (s.specific_force_in_body_mps2.norm() - 9.78).abs()
            })
            .fold(0.0, f64::max);
        assert!(dev > 0.3, "{dev}");
        // and the rate and specific force agree with the attitude (as every trajectory)
        let s0 = tr.state(100.0);
        let s1 = tr.state(100.01);
        let w = (s0.ned_from_body.inverse() * s1.ned_from_body).scaled_axis() / 0.01;
        assert!((w - s0.rate_in_body_rps).norm() < 0.01);
    }
}
