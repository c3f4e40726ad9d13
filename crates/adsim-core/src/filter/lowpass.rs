//! A second-order Butterworth low-pass of a 3-vector (or of `C` of them side by side, as one
//! 3×`C` matrix: the same filter on each, sharing its coefficients and its phase), for samples
//! at any (varying) interval.
//!
//! Parametrised as VQF does (Laidig & Seel 2023, §3.2): by the time constant `τ` of the damped,
//! non-oscillating part of the step response, cutoff `f_c = √2 / (2π τ)`; discretised by the
//! bilinear transform with pre-warping for the actual sample interval `Δt` (the coefficients
//! are recomputed when `Δt` changes, so the filter's time constant does not depend on the rate).
//! Until `τ` has elapsed the output is the mean of the samples so far, and the filter then
//! starts in the steady state of that mean, so that no single early sample dominates.
//!
//! Why second order: a vehicle's velocity is bounded, so its linear acceleration `a = dv/dt`
//! low-passed in an inertial frame is `H(s)·s·v`. At a frequency `ω` well above the cutoff, a
//! first-order low-pass leaves `|a|/(ωτ)` of it, a second-order one `|a|·2/(ωτ)²`: against the
//! back-and-forth of a hand-held or towed sensor (about 1 Hz) that is 10–20 times less.

use crate::float;
use crate::math::SMatrix;

/// Beyond this `π f_c Δt` (close to π/2) the bilinear transform degenerates: the sample interval
/// is a large fraction of the time constant, and the filter restarts from the sample.
const MAX_WARPED: f64 = 1.2;

/// `C` columns filtered as `C` filters of one column each would filter them, value by value
/// (the arithmetic is per element), at the cost of one filter's bookkeeping.
#[derive(Clone, Copy, Debug)]
pub(super) struct Lowpass2<const C: usize = 1> {
    tau_s: f64,
    /// Interval the coefficients were computed for (NaN: none yet).
    coeff_dt_s: f64,
    b0: f64,
    a1: f64,
    a2: f64,
    /// Direct form II transposed state.
    s0: SMatrix<f64, 3, C>,
    s1: SMatrix<f64, 3, C>,
    /// The last output.
    last: SMatrix<f64, 3, C>,
    /// Averaging phase: sum of the samples and the time they cover; `running` after it.
    sum: SMatrix<f64, 3, C>,
    count: u32,
    elapsed_s: f64,
    running: bool,
}

impl<const C: usize> Lowpass2<C> {
    pub(super) fn new(tau_s: f64) -> Self {
        Self {
            tau_s,
            coeff_dt_s: f64::NAN,
            b0: 0.0,
            a1: 0.0,
            a2: 0.0,
            s0: SMatrix::zeros(),
            s1: SMatrix::zeros(),
            last: SMatrix::zeros(),
            sum: SMatrix::zeros(),
            count: 0,
            elapsed_s: 0.0,
            running: false,
        }
    }

    /// Forgets the history: the next sample starts the averaging phase.
    pub(super) fn reset(&mut self) {
        *self = Self {
            coeff_dt_s: self.coeff_dt_s,
            b0: self.b0,
            a1: self.a1,
            a2: self.a2,
            ..Self::new(self.tau_s)
        };
    }

    /// Whether the averaging phase is over.
    #[cfg(test)]
    pub(super) fn is_running(&self) -> bool {
        self.running
    }

    fn coefficients(&mut self, dt_s: f64) -> bool {
        if dt_s == self.coeff_dt_s {
            return true;
        }
        let fc = core::f64::consts::SQRT_2 / (2.0 * core::f64::consts::PI * self.tau_s);
        let warped = core::f64::consts::PI * fc * dt_s;
        if !(warped > 0.0 && warped < MAX_WARPED) {
            return false;
        }
        let c = float::tan(warped);
        let d = c * c + core::f64::consts::SQRT_2 * c + 1.0;
        let b0 = c * c / d;
        let a1 = 2.0 * (c * c - 1.0) / d;
        let a2 = (1.0 - core::f64::consts::SQRT_2 * c + c * c) / d;
        // adapt the state to the new coefficients so that the output does not jump (exact at
        // steady state, where it matters; VQF's filterAdaptStateForCoeffChange)
        if self.running && !self.coeff_dt_s.is_nan() {
            let y = self.last;
            self.s0 += y * (self.b0 - b0);
            self.s1 += y * (2.0 * self.b0 - 2.0 * b0 - self.a1 + a1);
        }
        self.b0 = b0;
        self.a1 = a1;
        self.a2 = a2;
        self.coeff_dt_s = dt_s;
        true
    }

    /// Filters the sample `x`, taken `dt_s` after the previous one; returns the output.
    pub(super) fn update(&mut self, x: SMatrix<f64, 3, C>, dt_s: f64) -> SMatrix<f64, 3, C> {
        if !self.running {
            self.sum += x;
            self.count += 1;
            self.elapsed_s += dt_s.max(0.0);
            let mean = self.sum / f64::from(self.count);
            if self.elapsed_s >= self.tau_s && self.coefficients(dt_s) {
                self.s0 = mean * (1.0 - self.b0);
                self.s1 = mean * (self.b0 - self.a2);
                self.running = true;
            }
            self.last = mean;
            return mean;
        }
        if !self.coefficients(dt_s) {
            // an interval too long for the discretisation: start again from this sample
            self.reset();
            return self.update(x, 0.0);
        }
        let (b0, a1, a2) = (self.b0, self.a1, self.a2);
        let y = x * b0 + self.s0;
        self.s0 = x * (2.0 * b0) - y * a1 + self.s1;
        self.s1 = x * b0 - y * a2;
        self.last = y;
        y
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::math::Vector3;

    fn run(tau: f64, dt: f64, secs: f64, f: impl Fn(f64) -> f64) -> Vec<(f64, f64)> {
        let mut lp = Lowpass2::new(tau);
        let mut out = Vec::new();
        let mut t = 0.0;
        while t < secs {
            let y = lp.update(Vector3::new(f(t), 0.0, 0.0), dt);
            out.push((t, y.x));
            t += dt;
        }
        out
    }

    #[test]
    fn unit_dc_gain_and_the_averaging_start() {
        let out = run(1.0, 0.01, 20.0, |_| 3.0);
        assert!(out.iter().all(|(_, y)| (y - 3.0).abs() < 1e-9));
        let mut lp = Lowpass2::new(1.0);
        let y = lp.update(Vector3::new(2.0, 0.0, 0.0), 0.1);
        assert_eq!(y.x, 2.0);
        let y = lp.update(Vector3::new(4.0, 0.0, 0.0), 0.1);
        assert_eq!(y.x, 3.0);
        assert!(!lp.is_running());
    }

    #[test]
    fn attenuation_is_second_order_and_independent_of_the_rate() {
        // a 1 Hz sine through τ = 3 s: |H| = 1/√(1 + (f/f_c)⁴) with f_c = √2/(2π·3) = 0.075 Hz
        let fc = core::f64::consts::SQRT_2 / (2.0 * core::f64::consts::PI * 3.0);
        let expected = 1.0 / (1.0 + (1.0 / fc).powi(4)).sqrt();
        for dt in [1.0 / 20.0, 1.0 / 285.714, 1.0 / 1000.0] {
            let out = run(3.0, dt, 60.0, |t| (2.0 * core::f64::consts::PI * t).sin());
            let amp = out
                .iter()
                .filter(|(t, _)| *t > 40.0)
                .map(|(_, y)| y.abs())
                .fold(0.0, f64::max);
            // the bilinear transform is exact at the cutoff, close to it at 1 Hz
            assert!(
                (amp / expected - 1.0).abs() < 0.05,
                "dt {dt}: {amp} vs {expected}"
            );
        }
    }

    #[test]
    fn a_change_of_interval_does_not_jump_the_output() {
        let mut lp = Lowpass2::new(2.0);
        for _ in 0..1000 {
            lp.update(Vector3::new(1.0, -2.0, 5.0), 0.01);
        }
        let y = lp.update(Vector3::new(1.0, -2.0, 5.0), 0.05);
        assert!((y - Vector3::new(1.0, -2.0, 5.0)).norm() < 1e-9);
        // an interval of 5 s against τ = 2 s: restarts from the sample
        let y = lp.update(Vector3::new(7.0, 0.0, 0.0), 5.0);
        assert_eq!(y, Vector3::new(7.0, 0.0, 0.0));
    }

    #[test]
    fn columns_side_by_side_are_filtered_as_filters_of_one_column_each() {
        // through the averaging phase, a change of interval (the state adapted) and a restart
        let mut bank = Lowpass2::<4>::new(0.5);
        let mut single = [Lowpass2::new(0.5); 4];
        let dts = [0.0, 0.01, 0.01, 0.02, 0.01, 0.3, 0.01, 1.0, 0.01, 0.01];
        for step in 0..400 {
            let dt = dts[step % dts.len()];
            let x = SMatrix::<f64, 3, 4>::from_fn(|i, k| {
                let a = (step * 7 + i * 3 + k) as f64;
                (a * 0.37).sin() * 9.81 + (k as f64) * 0.1
            });
            let y = bank.update(x, dt);
            for (k, lp) in single.iter_mut().enumerate() {
                let yk = lp.update(x.column(k).into_owned(), dt);
                assert_eq!(y.column(k).into_owned(), yk, "step {step} column {k}");
            }
        }
        bank.reset();
        single.iter_mut().for_each(Lowpass2::reset);
        let x = SMatrix::<f64, 3, 4>::from_element(2.5);
        let y = bank.update(x, 0.01);
        for (k, lp) in single.iter_mut().enumerate() {
            assert_eq!(
                y.column(k).into_owned(),
                lp.update(x.column(k).into_owned(), 0.01)
            );
        }
    }
}
