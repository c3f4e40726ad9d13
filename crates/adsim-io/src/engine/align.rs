//! The one causal time aligner (DESIGN.md, "Time alignment"), used live and offline alike.
//!
//! An epoch opens at each accelerometer (IMU) sample and closes when the first magnetometer
//! sample at or after it arrives; the field is linearly interpolated to the IMU time from the
//! magnetometer samples on either side. The reference vectors are the IGRF field and WGS-84
//! gravity at the latest usable GPS fix (PDOP below the limit), or at a configured site when no
//! usable fix has been seen; epochs without a current usable fix are flagged.
//!
//! The accelerometer's reference is the specific force `a_n − g_n`: the vehicle's own
//! acceleration `a_n` comes from the velocity of the usable fixes received up to the epoch
//! (`adsim_core::motion::acceleration_from_velocity`: the difference of the last two, held,
//! with the velocity noise and the hold's lag as its variance; its turn part made current from
//! the epoch's gyro rate and the last velocity, `adsim_core::motion::with_turn_rate`), and is zero (the rest
//! reference `(0, 0, −g)`, as before) when it is not known or not significant: no GPS,
//! `--no-gps` with a site, PDOP above the limit, a gap, or a vehicle at rest whose velocity
//! difference is noise. Only fixes already received are used, so live and offline agree.
//!
//! A fix with PDOP at or above the limit loses its velocity with its position, although a 3-D
//! solution's Doppler velocity still measures the motion. Keeping it (σ × PDOP / limit) was
//! measured on street-dynamic 380 s: calibrated QUEST z² sum 34.2 → 17.7 (seeds 401–412) and
//! 4.37 → 3.33 (413–420), and the filter's low-passed reference error in those stretches
//! 1.0 → 0.45 m/s² rms; but the filter's z² sum rose 9.07 → 12.13 on 413–420 (heading rms
//! 1.31 → 1.52°), whose error is a tilt the filter holds for minutes (the accelerometer's
//! horizontal bias, held at its prior, leaves it almost no weight) and which the stretches
//! without a removed acceleration happened to pull back (ARCHITECTURE.md, "Known gaps"). So
//! it is not used until the filter handles that bias.
//!
//! **Design decision:** the aligner is causal and deterministic — it only ever uses samples that
//! have arrived, in arrival order — so replaying a run file through it gives exactly the epochs
//! the live logger produced. Times are the host receive times (`log_time`, ns since the Unix
//! epoch).

use std::collections::VecDeque;

use adsim_core::geomag::{Geodetic, igrf, normal_gravity_mps2};
use adsim_core::motion::{
    AccelerationConfig, JERK_WINDOW, VelocityFix, acceleration_from_velocity, with_turn_rate,
    yaw_rate_about_down,
};
use adsim_core::time::decimal_year_from_unix_ns;

use crate::protocol::z12::GpsFix;

/// Default PDOP limit: fixes with PDOP ≥ 5 are not used (as in the experiment). Defined once,
/// with the fix tracker that applies it.
pub use crate::protocol::z12::fix::DEFAULT_PDOP_LIMIT;
/// Default longest magnetometer interval interpolated over: 5 samples at 50 Hz. Beyond it the
/// field at the epoch is not known well enough and the epoch is dropped (counted).
pub const DEFAULT_MAX_MAG_GAP_NS: i64 = 100_000_000;
/// Default age after which the last usable fix is flagged stale (GPS is 1 Hz: 5 missed fixes).
pub const DEFAULT_MAX_FIX_AGE_NS: i64 = 5_000_000_000;
/// Default bound on epochs waiting for a magnetometer sample (a stalled magnetometer must not
/// grow memory): 5 s of IMU at 20 Hz. The oldest are dropped first.
pub const DEFAULT_MAX_PENDING: usize = 100;
/// Magnetometer samples kept for interpolating late IMU samples.
const MAG_HISTORY: usize = 8;
/// Default σ per axis of a fix's velocity (m/s): a geodetic receiver's Doppler velocity, about
/// 0.025 m/s rms at 1 Hz, with the resolution of the speed over ground the Z-12 sends (0.1
/// knot in `$PASHR,POS` and VTG: 0.015 m/s rms).
pub const DEFAULT_GPS_VELOCITY_SIGMA_MPS: f64 = 0.03;
/// Velocity fixes kept: the last two and the intervals before them that the acceleration's
/// change is judged on.
const VELOCITY_HISTORY: usize = JERK_WINDOW + 2;

/// Configuration of the [`Aligner`].
#[derive(Clone, Debug, PartialEq)]
pub struct AlignConfig {
    /// Fixes with PDOP at or above this are not used (default [`DEFAULT_PDOP_LIMIT`]).
    pub pdop_limit: f64,
    /// Reference position used while no usable fix has been seen (`--site LAT,LON,HEIGHT`).
    pub site: Option<Geodetic>,
    /// Longest magnetometer interval interpolated over (default [`DEFAULT_MAX_MAG_GAP_NS`]).
    pub max_mag_gap_ns: i64,
    /// A usable fix older than this is flagged stale (default [`DEFAULT_MAX_FIX_AGE_NS`]).
    pub max_fix_age_ns: i64,
    /// Bound on open epochs (default [`DEFAULT_MAX_PENDING`]).
    pub max_pending: usize,
    /// Mark every epoch as having reconstructed (not host-stamped) times: set for imported
    /// bare captures.
    pub reconstructed_time: bool,
    /// The vehicle's acceleration from the fixes' velocity in the accelerometer's reference
    /// (see the module documentation); `None`: always the rest reference.
    pub vehicle_acceleration: Option<AccelerationConfig>,
    /// σ per axis of a fix's velocity (m/s; default [`DEFAULT_GPS_VELOCITY_SIGMA_MPS`]).
    pub gps_velocity_sigma_mps: f64,
}

impl Default for AlignConfig {
    fn default() -> Self {
        AlignConfig {
            pdop_limit: DEFAULT_PDOP_LIMIT,
            site: None,
            max_mag_gap_ns: DEFAULT_MAX_MAG_GAP_NS,
            max_fix_age_ns: DEFAULT_MAX_FIX_AGE_NS,
            max_pending: DEFAULT_MAX_PENDING,
            reconstructed_time: false,
            vehicle_acceleration: Some(AccelerationConfig::default()),
            gps_velocity_sigma_mps: DEFAULT_GPS_VELOCITY_SIGMA_MPS,
        }
    }
}

/// The reference vectors of an epoch, in NED.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct ReferenceVectors {
    /// IGRF-14 field at the reference position and time (nT, NED).
    pub mag_in_ned_nt: [f64; 3],
    /// WGS-84 normal gravity at the reference position (m/s²); the specific force at rest is
    /// `(0, 0, −gravity_mps2)` in NED.
    pub gravity_mps2: f64,
    /// Where the references were evaluated.
    pub position: Geodetic,
    /// True when the position came from a GPS fix (possibly an older one), false for the site.
    pub from_fix: bool,
    /// The vehicle's own acceleration (NED, m/s²) from the GPS velocity; zero when not known
    /// (see the module documentation).
    pub vehicle_accel_ned_mps2: [f64; 3],
    /// Its variance per NED axis ((m/s²)²); zero when not known.
    pub vehicle_accel_var_mps2: [f64; 3],
}

impl ReferenceVectors {
    /// The specific force in NED: `(0, 0, −g)` at rest, `a_n − g_n` with the vehicle's
    /// acceleration.
    pub fn specific_force_in_ned_mps2(&self) -> [f64; 3] {
        let a = self.vehicle_accel_ned_mps2;
        [a[0], a[1], a[2] - self.gravity_mps2]
    }

    /// Whether the vehicle's acceleration is in the reference.
    pub fn has_vehicle_acceleration(&self) -> bool {
        self.vehicle_accel_var_mps2.iter().any(|&v| v > 0.0)
    }
}

/// Quality flags of an epoch.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct EpochFlags {
    /// No usable fix now: none received yet, or the latest fix has PDOP at or above the limit
    /// (or no position). The reference comes from the last usable fix or the site.
    pub no_usable_fix: bool,
    /// The reference position is the configured site, not a fix.
    pub site_reference: bool,
    /// The last usable fix is older than `max_fix_age_ns`.
    pub stale_fix: bool,
    /// Times were reconstructed from nominal rates (imported bare captures).
    pub reconstructed_time: bool,
}

/// One aligned epoch: the inputs of one attitude solution.
#[derive(Copy, Clone, Debug, PartialEq)]
pub struct Epoch {
    /// Epoch time: the IMU sample's receive time (ns since the Unix epoch, UTC).
    pub t_ns: i64,
    /// Magnetometer field interpolated to `t_ns` (nT, sensor frame, uncalibrated).
    pub mag_nt: [f64; 3],
    /// Receive time of the magnetometer sample that closed the epoch.
    pub closed_by_mag_ns: i64,
    /// Specific force (m/s², sensor frame, uncalibrated).
    pub accel_mps2: [f64; 3],
    /// Angular rate (rad/s, sensor frame).
    pub rate_rps: [f64; 3],
    /// Reference vectors.
    pub reference: ReferenceVectors,
    /// Quality flags.
    pub flags: EpochFlags,
}

/// Counters of what the aligner did with its input.
#[derive(Copy, Clone, Debug, Default, PartialEq, Eq)]
pub struct AlignStats {
    /// Epochs produced.
    pub epochs: u64,
    /// Epochs flagged `no_usable_fix`.
    pub epochs_without_usable_fix: u64,
    /// IMU samples dropped: before the first magnetometer sample.
    pub dropped_before_first_mag: u64,
    /// IMU samples dropped: the magnetometer interval around them exceeded `max_mag_gap_ns`.
    pub dropped_mag_gap: u64,
    /// IMU samples dropped: no reference yet (no usable fix and no site).
    pub dropped_no_reference: u64,
    /// IMU samples dropped: too many open epochs (the magnetometer stalled).
    pub dropped_overflow: u64,
    /// Magnetometer samples ignored because their time was not after the previous one's.
    pub mag_out_of_order: u64,
    /// Fixes received, and how many were usable.
    pub fixes: u64,
    /// Usable fixes received.
    pub usable_fixes: u64,
    /// Reference evaluations that failed (position or time outside the models' range).
    pub reference_errors: u64,
}

#[derive(Copy, Clone, Debug)]
struct ImuSample {
    t_ns: i64,
    accel: [f64; 3],
    rate: [f64; 3],
}

/// The causal aligner. Feed it samples in arrival order; it returns epochs as they close.
#[derive(Clone, Debug)]
pub struct Aligner {
    config: AlignConfig,
    mags: VecDeque<(i64, [f64; 3])>,
    pending: VecDeque<ImuSample>,
    ready: VecDeque<Epoch>,
    /// Reference from the last usable fix, and that fix's time.
    fix_reference: Option<(i64, ReferenceVectors)>,
    /// Time of the latest fix and whether it was usable.
    latest_fix: Option<(i64, bool)>,
    site_reference: Option<ReferenceVectors>,
    /// The usable fixes' velocities (times in s since `velocity_origin_ns`), oldest first.
    velocities: VecDeque<VelocityFix>,
    velocity_origin_ns: Option<i64>,
    last_reference_error: Option<String>,
    stats: AlignStats,
}

impl Aligner {
    /// A new aligner.
    pub fn new(config: AlignConfig) -> Self {
        Aligner {
            config,
            mags: VecDeque::with_capacity(MAG_HISTORY + 1),
            pending: VecDeque::new(),
            ready: VecDeque::new(),
            fix_reference: None,
            latest_fix: None,
            site_reference: None,
            velocities: VecDeque::with_capacity(VELOCITY_HISTORY + 1),
            velocity_origin_ns: None,
            last_reference_error: None,
            stats: AlignStats::default(),
        }
    }

    /// The configuration.
    pub fn config(&self) -> &AlignConfig {
        &self.config
    }

    /// What happened so far.
    pub fn stats(&self) -> AlignStats {
        self.stats
    }

    /// Why the last reference evaluation failed, if one did.
    pub fn last_reference_error(&self) -> Option<&str> {
        self.last_reference_error.as_deref()
    }

    /// A magnetometer sample (receive time, field in nT, sensor frame). Returns the oldest epoch
    /// this sample closed; if it closed more than one (after a magnetometer gap, or IMU samples
    /// that arrived late), the others come from [`Aligner::pop_epoch`].
    pub fn push_mag(&mut self, t_ns: i64, field_nt: [f64; 3]) -> Option<Epoch> {
        if self.mags.back().is_some_and(|&(t, _)| t_ns <= t) {
            self.stats.mag_out_of_order += 1;
            return self.ready.pop_front();
        }
        self.mags.push_back((t_ns, field_nt));
        if self.mags.len() > MAG_HISTORY {
            self.mags.pop_front();
        }
        while let Some(s) = self.pending.front().copied() {
            if s.t_ns > t_ns {
                break;
            }
            self.pending.pop_front();
            self.close(s);
        }
        self.ready.pop_front()
    }

    /// An IMU sample (receive time, specific force m/s², rate rad/s, sensor frame). It opens an
    /// epoch; if a magnetometer sample at or after its time has already arrived (late IMU data),
    /// the epoch closes at once and waits in [`Aligner::pop_epoch`].
    pub fn push_imu(&mut self, t_ns: i64, specific_force_mps2: [f64; 3], rate_rps: [f64; 3]) {
        let s = ImuSample {
            t_ns,
            accel: specific_force_mps2,
            rate: rate_rps,
        };
        if self.mags.back().is_some_and(|&(t, _)| t >= t_ns) {
            self.close(s);
            return;
        }
        // Keep the open epochs in time order (arrival order nearly always is).
        let at = self
            .pending
            .iter()
            .rposition(|p| p.t_ns <= t_ns)
            .map_or(0, |i| i + 1);
        self.pending.insert(at, s);
        while self.pending.len() > self.config.max_pending.max(1) {
            self.pending.pop_front();
            self.stats.dropped_overflow += 1;
        }
    }

    /// A GPS fix (receive time of the sentence that completed it). A usable fix (flagged usable,
    /// with a position, PDOP below the limit when known) becomes the reference position.
    pub fn push_fix(&mut self, t_ns: i64, fix: &GpsFix) {
        self.stats.fixes += 1;
        let pdop_ok = fix.pdop.is_none_or(|p| p < self.config.pdop_limit);
        let finite = fix.lat_deg.is_finite() && fix.lon_deg.is_finite() && fix.height_m.is_finite();
        let usable = fix.usable && pdop_ok && finite;
        self.latest_fix = Some((t_ns, usable));
        if !usable {
            return;
        }
        self.stats.usable_fixes += 1;
        self.push_velocity(t_ns, fix);
        let position = Geodetic {
            lat_deg: fix.lat_deg,
            lon_deg: fix.lon_deg,
            height_m: fix.height_m,
        };
        let time_ns = fix.time_unix_ns.unwrap_or(t_ns);
        match self.reference_at(position, time_ns, true) {
            Some(r) => self.fix_reference = Some((t_ns, r)),
            None => self.latest_fix = Some((t_ns, false)),
        }
    }

    /// Keeps a usable fix's velocity (receive time) for the vehicle's acceleration.
    fn push_velocity(&mut self, t_ns: i64, fix: &GpsFix) {
        let Some(v) = fix
            .velocity_ned_mps
            .filter(|v| v.iter().all(|x| x.is_finite()))
        else {
            return;
        };
        let sigma = self.config.gps_velocity_sigma_mps;
        if self.config.vehicle_acceleration.is_none() || !(sigma.is_finite() && sigma > 0.0) {
            return;
        }
        let origin = *self.velocity_origin_ns.get_or_insert(t_ns);
        let t_s = t_ns.saturating_sub(origin) as f64 * 1e-9;
        if self.velocities.back().is_some_and(|f| t_s <= f.t_s) {
            // time went backwards (or a repeated stamp): the history is not one sequence
            self.velocities.clear();
        }
        self.velocities.push_back(VelocityFix {
            t_s,
            velocity_ned_mps: v,
            sigma_mps: [sigma; 3],
        });
        while self.velocities.len() > VELOCITY_HISTORY {
            self.velocities.pop_front();
        }
    }

    /// The vehicle's acceleration at `t_ns` from the velocities received at or before it:
    /// (acceleration, variance), zero when not known. With the epoch's IMU sample, its turn
    /// part is the current one (`with_turn_rate`).
    fn vehicle_acceleration(
        &mut self,
        t_ns: i64,
        imu: Option<&ImuSample>,
        gravity_mps2: f64,
    ) -> ([f64; 3], [f64; 3]) {
        let (Some(config), Some(origin)) =
            (self.config.vehicle_acceleration, self.velocity_origin_ns)
        else {
            return ([0.0; 3], [0.0; 3]);
        };
        let t_s = t_ns.saturating_sub(origin) as f64 * 1e-9;
        let v = self.velocities.make_contiguous();
        let k = v.partition_point(|f| f.t_s <= t_s);
        let Some(held) = acceleration_from_velocity(&v[..k], t_s, &config) else {
            return ([0.0; 3], [0.0; 3]);
        };
        // (`acceleration_from_velocity` returned a value: at least two fixes up to `k`)
        let turned = imu
            .and_then(|s| yaw_rate_about_down(s.rate, s.accel, gravity_mps2))
            .zip(k.checked_sub(2).and_then(|i| v.get(i..k)))
            .map_or(held, |(w, two)| {
                let (v0, v1) = (&two[0], &two[1]);
                with_turn_rate(
                    &held,
                    v0.velocity_ned_mps,
                    v1.velocity_ned_mps,
                    v1.t_s - v0.t_s,
                    t_s - v1.t_s,
                    w,
                )
            });
        (turned.accel_ned_mps2, turned.variance_mps2)
    }

    /// The next epoch already closed, if any.
    pub fn pop_epoch(&mut self) -> Option<Epoch> {
        self.ready.pop_front()
    }

    /// The reference vectors and flags an epoch at `t_ns` would get now (for selecting
    /// calibration data with the same reference logic), without an IMU sample: the vehicle's
    /// acceleration is the held difference, with no current turn part. `None` without a usable
    /// fix or site.
    pub fn reference_now(&mut self, t_ns: i64) -> Option<(ReferenceVectors, EpochFlags)> {
        self.reference_for(t_ns, None)
    }

    /// Epochs still open (waiting for a magnetometer sample).
    pub fn open_epochs(&self) -> usize {
        self.pending.len()
    }

    fn reference_at(
        &mut self,
        position: Geodetic,
        t_ns: i64,
        from_fix: bool,
    ) -> Option<ReferenceVectors> {
        let year = decimal_year_from_unix_ns(t_ns);
        let field = igrf(&position, year);
        let gravity = normal_gravity_mps2(position.lat_deg, position.height_m);
        match (field, gravity) {
            (Ok(f), Ok(g)) => Some(ReferenceVectors {
                mag_in_ned_nt: [f.in_ned_nt.x, f.in_ned_nt.y, f.in_ned_nt.z],
                gravity_mps2: g,
                position,
                from_fix,
                vehicle_accel_ned_mps2: [0.0; 3],
                vehicle_accel_var_mps2: [0.0; 3],
            }),
            (Err(e), _) | (_, Err(e)) => {
                self.stats.reference_errors += 1;
                self.last_reference_error =
                    Some(format!("reference at {position:?}, year {year:.3}: {e}"));
                None
            }
        }
    }

    fn close(&mut self, s: ImuSample) {
        // Bracket: the latest magnetometer sample at or before the IMU time and the first after.
        let after = self.mags.iter().position(|&(t, _)| t >= s.t_ns);
        let Some(ia) = after else {
            // Cannot happen (callers close only when a later sample exists); keep it open.
            self.pending.push_front(s);
            return;
        };
        let (t1, m1) = self.mags[ia];
        let (t0, m0) = if t1 == s.t_ns {
            (t1, m1)
        } else if ia == 0 {
            self.stats.dropped_before_first_mag += 1;
            return;
        } else {
            self.mags[ia - 1]
        };
        if t1 - t0 > self.config.max_mag_gap_ns {
            self.stats.dropped_mag_gap += 1;
            return;
        }
        let w = if t1 == t0 {
            0.0
        } else {
            (s.t_ns - t0) as f64 / (t1 - t0) as f64
        };
        let mag = [0, 1, 2].map(|i| m0[i] + w * (m1[i] - m0[i]));
        let Some((reference, flags)) = self.reference_for(s.t_ns, Some(&s)) else {
            self.stats.dropped_no_reference += 1;
            return;
        };
        self.stats.epochs += 1;
        if flags.no_usable_fix {
            self.stats.epochs_without_usable_fix += 1;
        }
        self.ready.push_back(Epoch {
            t_ns: s.t_ns,
            mag_nt: mag,
            closed_by_mag_ns: t1,
            accel_mps2: s.accel,
            rate_rps: s.rate,
            reference,
            flags,
        });
    }

    fn reference_for(
        &mut self,
        t_ns: i64,
        imu: Option<&ImuSample>,
    ) -> Option<(ReferenceVectors, EpochFlags)> {
        let mut flags = EpochFlags {
            reconstructed_time: self.config.reconstructed_time,
            no_usable_fix: !matches!(self.latest_fix, Some((_, true))),
            ..EpochFlags::default()
        };
        if let Some((t_fix, mut r)) = self.fix_reference {
            flags.stale_fix = t_ns - t_fix > self.config.max_fix_age_ns;
            (r.vehicle_accel_ned_mps2, r.vehicle_accel_var_mps2) =
                self.vehicle_acceleration(t_ns, imu, r.gravity_mps2);
            return Some((r, flags));
        }
        let site = self.config.site?;
        if self.site_reference.is_none() {
            self.site_reference = self.reference_at(site, t_ns, false);
        }
        flags.site_reference = true;
        self.site_reference.map(|r| (r, flags))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;

    const MS: i64 = 1_000_000;
    /// 2011-09-28 14:14:15 UTC.
    const T0: i64 = 1_317_219_255_000_000_000;

    fn fix(pdop: f64) -> GpsFix {
        let mut f = GpsFix::at(-23.208_449_75, -45.861_381_41, 609.222, Some(T0));
        f.pdop = Some(pdop);
        f.usable = pdop < 5.0;
        f
    }

    fn site() -> Geodetic {
        Geodetic {
            lat_deg: -23.2,
            lon_deg: -45.86,
            height_m: 600.0,
        }
    }

    #[test]
    fn epoch_closes_on_the_first_mag_after_the_imu_sample_with_interpolated_field() {
        let mut a = Aligner::new(AlignConfig::default());
        a.push_fix(T0, &fix(2.0));
        assert_eq!(a.push_mag(T0, [100.0, 0.0, -50.0]), None);
        a.push_imu(T0 + 5 * MS, [0.0, 0.0, -9.8], [0.0; 3]);
        // Still open: no magnetometer sample after it yet.
        assert_eq!(a.open_epochs(), 1);
        let e = a
            .push_mag(T0 + 20 * MS, [200.0, 40.0, -50.0])
            .expect("closed");
        assert_eq!(e.t_ns, T0 + 5 * MS);
        assert_eq!(e.closed_by_mag_ns, T0 + 20 * MS);
        // 5 ms of 20 ms: a quarter of the way.
        assert_eq!(e.mag_nt, [125.0, 10.0, -50.0]);
        assert_eq!(e.accel_mps2, [0.0, 0.0, -9.8]);
        assert!(!e.flags.no_usable_fix && !e.flags.site_reference && e.reference.from_fix);
        assert_eq!(a.open_epochs(), 0);
        assert_eq!(a.stats().epochs, 1);
    }

    #[test]
    fn reference_is_igrf_and_gravity_at_the_fix() {
        let mut a = Aligner::new(AlignConfig::default());
        a.push_fix(T0, &fix(2.0));
        a.push_mag(T0, [0.0; 3]);
        a.push_imu(T0 + MS, [0.0; 3], [0.0; 3]);
        let e = a.push_mag(T0 + 20 * MS, [0.0; 3]).unwrap();
        let f = fix(2.0);
        let pos = Geodetic {
            lat_deg: f.lat_deg,
            lon_deg: f.lon_deg,
            height_m: f.height_m,
        };
        let expect = igrf(&pos, decimal_year_from_unix_ns(T0)).unwrap().in_ned_nt;
        assert_eq!(e.reference.mag_in_ned_nt, [expect.x, expect.y, expect.z]);
        // INPE, 2011: total field about 23 µT, pointing up (negative inclination).
        let total = expect.norm();
        assert!((22_000.0..24_500.0).contains(&total), "{total}");
        assert!(expect.z < 0.0);
        assert!(
            (e.reference.gravity_mps2 - 9.787).abs() < 0.01,
            "{}",
            e.reference.gravity_mps2
        );
    }

    #[test]
    fn fix_with_high_pdop_is_not_used_and_epochs_are_flagged() {
        let mut a = Aligner::new(AlignConfig::default());
        a.push_fix(T0, &fix(2.0));
        let mut high = fix(6.0);
        high.lat_deg = 10.0; // would move the reference far away if it were used
        high.usable = true; // even if the tracker said usable, PDOP ≥ 5 is not used
        a.push_fix(T0 + 1_000 * MS, &high);
        a.push_mag(T0 + 1_000 * MS, [0.0; 3]);
        a.push_imu(T0 + 1_005 * MS, [0.0; 3], [0.0; 3]);
        let e = a.push_mag(T0 + 1_020 * MS, [0.0; 3]).unwrap();
        assert!(e.flags.no_usable_fix);
        assert!(e.reference.from_fix);
        assert!((e.reference.position.lat_deg - fix(2.0).lat_deg).abs() < 1e-12);
        assert_eq!(a.stats().usable_fixes, 1);
        assert_eq!(a.stats().epochs_without_usable_fix, 1);
    }

    #[test]
    fn without_fix_the_site_is_used_and_flagged_and_without_site_nothing_is_emitted() {
        let mut a = Aligner::new(AlignConfig {
            site: Some(site()),
            ..AlignConfig::default()
        });
        a.push_mag(T0, [0.0; 3]);
        a.push_imu(T0 + MS, [0.0; 3], [0.0; 3]);
        let e = a.push_mag(T0 + 20 * MS, [0.0; 3]).unwrap();
        assert!(e.flags.site_reference && e.flags.no_usable_fix && !e.reference.from_fix);
        assert_eq!(e.reference.position, site());

        let mut b = Aligner::new(AlignConfig::default());
        b.push_mag(T0, [0.0; 3]);
        b.push_imu(T0 + MS, [0.0; 3], [0.0; 3]);
        assert_eq!(b.push_mag(T0 + 20 * MS, [0.0; 3]), None);
        assert_eq!(b.stats().dropped_no_reference, 1);
    }

    #[test]
    fn a_later_usable_fix_replaces_the_site_and_old_fixes_become_stale() {
        let mut a = Aligner::new(AlignConfig {
            site: Some(site()),
            ..AlignConfig::default()
        });
        a.push_fix(T0, &fix(2.0));
        a.push_mag(T0, [0.0; 3]);
        a.push_imu(T0 + 6_000 * MS, [0.0; 3], [0.0; 3]);
        let e = a.push_mag(T0 + 6_010 * MS, [0.0; 3]);
        // The magnetometer gap (6 s) is too long to interpolate over: dropped, counted.
        assert_eq!(e, None);
        assert_eq!(a.stats().dropped_mag_gap, 1);
        a.push_imu(T0 + 6_015 * MS, [0.0; 3], [0.0; 3]);
        let e = a.push_mag(T0 + 6_030 * MS, [0.0; 3]).unwrap();
        assert!(e.reference.from_fix && !e.flags.site_reference);
        assert!(e.flags.stale_fix, "the fix is 6 s old");
    }

    #[test]
    fn imu_before_the_first_mag_is_dropped_and_late_imu_closes_at_once() {
        let mut a = Aligner::new(AlignConfig {
            site: Some(site()),
            ..AlignConfig::default()
        });
        a.push_imu(T0, [1.0; 3], [0.0; 3]);
        assert_eq!(a.push_mag(T0 + 10 * MS, [0.0; 3]), None);
        assert_eq!(a.stats().dropped_before_first_mag, 1);
        a.push_mag(T0 + 30 * MS, [30.0, 0.0, 0.0]);
        // Arrives after the 30 ms sample but is stamped 20 ms: interpolated between 10 and 30.
        a.push_imu(T0 + 20 * MS, [2.0; 3], [0.0; 3]);
        let e = a.pop_epoch().unwrap();
        assert_eq!(e.mag_nt[0], 15.0);
        assert_eq!(a.pop_epoch(), None);
    }

    #[test]
    fn several_epochs_closed_by_one_mag_sample_all_come_out_in_order() {
        let mut a = Aligner::new(AlignConfig {
            site: Some(site()),
            ..AlignConfig::default()
        });
        a.push_mag(T0, [0.0; 3]);
        a.push_imu(T0 + 10 * MS, [0.0; 3], [0.0; 3]);
        a.push_imu(T0 + 30 * MS, [0.0; 3], [0.0; 3]);
        let first = a.push_mag(T0 + 40 * MS, [40.0, 0.0, 0.0]).unwrap();
        let second = a.pop_epoch().unwrap();
        assert_eq!((first.t_ns, second.t_ns), (T0 + 10 * MS, T0 + 30 * MS));
        assert_eq!((first.mag_nt[0], second.mag_nt[0]), (10.0, 30.0));
        assert_eq!(a.pop_epoch(), None);
    }

    /// Fixes once a second from `T0` with velocity `v(k)` (the k-th second), then an epoch at
    /// `at_ms` after `T0`: its reference.
    fn reference_with_fixes(
        config: AlignConfig,
        fixes: usize,
        v: impl Fn(usize) -> Option<[f64; 3]>,
        at_ms: i64,
    ) -> ReferenceVectors {
        let mut a = Aligner::new(config);
        for k in 0..fixes {
            let mut f = fix(2.0);
            f.velocity_ned_mps = v(k);
            a.push_fix(T0 + k as i64 * 1_000 * MS, &f);
        }
        a.push_mag(T0 + (at_ms - 10) * MS, [0.0; 3]);
        a.push_imu(T0 + at_ms * MS, [0.0; 3], [0.0; 3]);
        a.push_mag(T0 + (at_ms + 10) * MS, [0.0; 3])
            .expect("closed")
            .reference
    }

    #[test]
    fn the_gps_velocity_gives_the_vehicle_acceleration_in_the_reference() {
        // braking at 2 m/s² heading east: the specific force leans west
        let r = reference_with_fixes(
            AlignConfig::default(),
            6,
            |k| Some([0.0, 12.0 - 2.0 * k as f64, 0.0]),
            5_400,
        );
        assert!(r.has_vehicle_acceleration(), "{r:?}");
        let f = r.specific_force_in_ned_mps2();
        assert!(f[0].abs() < 1e-9 && (f[1] + 2.0).abs() < 1e-9, "{f:?}");
        assert_eq!(f[2], -r.gravity_mps2);
        // a constant deceleration: only the velocity noise (0.03 m/s, twice, over 1 s)
        assert!((r.vehicle_accel_var_mps2[1] - 0.0018).abs() < 1e-9, "{r:?}");
    }

    #[test]
    fn without_a_significant_acceleration_the_reference_is_the_rest_one() {
        let rest = |config: AlignConfig, v: Option<[f64; 3]>| {
            reference_with_fixes(config, 4, move |_| v, 3_500)
        };
        let at_rest = [0.0, 0.0, -rest(AlignConfig::default(), None).gravity_mps2];
        // no velocity in the fixes, a vehicle at rest, the estimate switched off
        for r in [
            rest(AlignConfig::default(), None),
            rest(AlignConfig::default(), Some([0.0; 3])),
            rest(
                AlignConfig {
                    vehicle_acceleration: None,
                    ..AlignConfig::default()
                },
                Some([0.0; 3]),
            ),
        ] {
            assert!(!r.has_vehicle_acceleration(), "{r:?}");
            assert_eq!(r.specific_force_in_ned_mps2(), at_rest);
            assert_eq!(r.vehicle_accel_var_mps2, [0.0; 3]);
        }
        // velocity noise alone (a few cm/s) is not an acceleration
        let noisy = reference_with_fixes(
            AlignConfig::default(),
            4,
            |k| Some([0.02 * (k % 2) as f64, -0.02 * (k % 2) as f64, 0.0]),
            3_500,
        );
        assert!(!noisy.has_vehicle_acceleration(), "{noisy:?}");
        // switched off, an accelerating vehicle is at rest as before
        let off = reference_with_fixes(
            AlignConfig {
                vehicle_acceleration: None,
                ..AlignConfig::default()
            },
            4,
            |k| Some([2.0 * k as f64, 0.0, 0.0]),
            3_500,
        );
        assert_eq!(off.specific_force_in_ned_mps2(), at_rest);
    }

    #[test]
    fn only_fixes_received_by_the_epoch_and_recent_enough_are_used() {
        let accelerating = |k: usize| Some([2.0 * k as f64, 0.0, 0.0]);
        // the epoch at 1.5 s sees the fixes at 0 and 1 s only; the same epoch with a third fix
        // received (at 2 s) before its closing magnetometer sample does not see that one either
        let mut a = Aligner::new(AlignConfig::default());
        for k in 0..2 {
            let mut f = fix(2.0);
            f.velocity_ned_mps = accelerating(k);
            a.push_fix(T0 + k as i64 * 1_000 * MS, &f);
        }
        a.push_mag(T0 + 1_490 * MS, [0.0; 3]);
        a.push_imu(T0 + 1_500 * MS, [0.0; 3], [0.0; 3]);
        let mut late = fix(2.0);
        late.velocity_ned_mps = Some([100.0, 0.0, 0.0]);
        a.push_fix(T0 + 1_505 * MS, &late);
        let e = a.push_mag(T0 + 1_510 * MS, [0.0; 3]).unwrap();
        assert!(
            (e.reference.vehicle_accel_ned_mps2[0] - 2.0).abs() < 1e-9,
            "{e:?}"
        );
        // an epoch 3 s after the last fix: too old, the rest reference
        let old = reference_with_fixes(AlignConfig::default(), 3, accelerating, 5_000);
        assert!(!old.has_vehicle_acceleration(), "{old:?}");
        // fixes with PDOP at the limit are not used: nothing to difference
        let mut b = Aligner::new(AlignConfig::default());
        for k in 0..3 {
            let mut f = fix(6.0);
            f.velocity_ned_mps = accelerating(k);
            b.push_fix(T0 + k as i64 * 1_000 * MS, &f);
        }
        b.push_fix(T0 + 3_000 * MS, &fix(2.0));
        b.push_mag(T0 + 3_490 * MS, [0.0; 3]);
        b.push_imu(T0 + 3_500 * MS, [0.0; 3], [0.0; 3]);
        let e = b.push_mag(T0 + 3_510 * MS, [0.0; 3]).unwrap();
        assert!(!e.reference.has_vehicle_acceleration(), "{e:?}");
    }

    #[test]
    fn a_steady_turn_gets_its_centripetal_acceleration_from_the_gyro_now() {
        // a car on a circle at 10 m/s turning right at 0.3 rad/s (17°/s): its acceleration is
        // ω s = 3 m/s² towards the centre, perpendicular to the velocity of the moment. The
        // difference of the last two fixes is the chord's, rotated back by ω (L) ≈ 0.4 rad at
        // L = 1.4 s; the gyro's rate and the last velocity give the acceleration of the epoch.
        let (speed, omega) = (10.0, 0.3);
        let velocity = |t: f64| [speed * (omega * t).cos(), speed * (omega * t).sin(), 0.0];
        let mut a = Aligner::new(AlignConfig::default());
        for k in 0..5 {
            let mut f = fix(2.0);
            f.velocity_ned_mps = Some(velocity(k as f64));
            a.push_fix(T0 + k as i64 * 1_000 * MS, &f);
        }
        let t = 5.4;
        let heading = omega * t;
        // level, the body's x along the velocity: the specific force is the centripetal
        // acceleration to the right and gravity up; the rate is about body z (down)
        let g = 9.787;
        a.push_mag(T0 + 5_390 * MS, [0.0; 3]);
        a.push_imu(T0 + 5_400 * MS, [0.0, omega * speed, -g], [0.0, 0.0, omega]);
        let r = a.push_mag(T0 + 5_410 * MS, [0.0; 3]).unwrap().reference;
        let truth = [
            -omega * speed * heading.sin(),
            omega * speed * heading.cos(),
            0.0,
        ];
        let got = r.vehicle_accel_ned_mps2;
        let error = ((got[0] - truth[0]).powi(2) + (got[1] - truth[1]).powi(2)).sqrt();
        // the fixes are 4 s of the circle's 21: the rate's projection on the gravity of the
        // site against 9.787 and the held speed are exact to the rounding of g
        assert!(
            error < 0.01,
            "error {error} m/s²: {got:?} against {truth:?}"
        );
        // and the variance still covers it
        assert!(error * error < r.vehicle_accel_var_mps2[0] + r.vehicle_accel_var_mps2[1]);
    }

    #[test]
    fn stalled_magnetometer_bounds_the_open_epochs() {
        let mut a = Aligner::new(AlignConfig {
            max_pending: 4,
            site: Some(site()),
            ..AlignConfig::default()
        });
        a.push_mag(T0, [0.0; 3]);
        for k in 1..=10 {
            a.push_imu(T0 + k * 50 * MS, [0.0; 3], [0.0; 3]);
        }
        assert_eq!(a.open_epochs(), 4);
        assert_eq!(a.stats().dropped_overflow, 6);
    }

    #[test]
    fn out_of_order_mag_is_ignored() {
        let mut a = Aligner::new(AlignConfig {
            site: Some(site()),
            ..AlignConfig::default()
        });
        a.push_mag(T0 + 10 * MS, [0.0; 3]);
        a.push_mag(T0 + 5 * MS, [0.0; 3]);
        a.push_mag(T0 + 10 * MS, [0.0; 3]);
        assert_eq!(a.stats().mag_out_of_order, 2);
    }
}
