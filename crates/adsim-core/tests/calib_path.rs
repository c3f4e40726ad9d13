//! The reference field's error along a vehicle's path (`calib::path`): a car driven round a
//! square block again and again meets the same field error at the same place, always at the
//! same heading there, so the magnitude fit absorbs it into ρ and the scale factors and no
//! number of laps averages it out. Monte Carlo over field draws: with the path term the σ of
//! ρ covers its error and stops shrinking with laps; without it (the solver's σ alone) it does
//! neither.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use adsim_core::calib::path::{PathCell, PathReference, path_reference_consider};
use adsim_core::calib::prior::HMR2300;
use adsim_core::calib::{
    Calibration, CalibrationParams, Input, Magnitudes, Model, ModelChoice, Options, ReferenceSigma,
    Sigmas, calibrate,
};
use adsim_core::math::Vector3;
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};
use rand_distr::{Distribution, Normal};

/// The field at the site (NED, nT): about INPE's.
const FIELD_NED_NT: [f64; 3] = [18_000.0, -6_500.0, -13_700.0];
const NOISE_NT: f64 = 5.0;
/// σ of the field's error per cell of the path, nT (street-dynamic's residuals show 12–29).
const PATH_SIGMA_NT: f64 = 20.0;
const CELL_M: f64 = 25.0;
const SIDE_M: f64 = 200.0;
const CORNER_R_M: f64 = 12.0;
const SPEED_MPS: f64 = 10.0;
const RATE_HZ: f64 = 10.0;

fn truth() -> CalibrationParams {
    CalibrationParams {
        bias: Vector3::new(3_000.0, -2_000.0, 1_500.0),
        // The horizontal model holds a, c, φ, λ: true at their nominal values here, so that
        // only the reference's error moves the estimate.
        scale: Vector3::new(1.0, 1.01, 1.0),
        misalignment_rad: Vector3::new(0.005, 0.0, 0.0),
    }
}

/// Position (north, east, m) and heading (rad) at distance `s` round the block (straights of
/// [`SIDE_M`] joined by right-hand quarter circles), the first side heading `heading0`.
fn pose(s: f64, heading0: f64) -> ([f64; 2], f64) {
    let corner = std::f64::consts::FRAC_PI_2 * CORNER_R_M;
    let leg = SIDE_M + corner;
    let lap = 4.0 * leg;
    let s = s.rem_euclid(lap);
    let k = (s / leg).floor().min(3.0);
    let along = s - k * leg;
    // Each leg starts where the last ended: walk the legs before this one.
    let mut p = [0.0f64, 0.0];
    let mut h = heading0;
    let advance = |p: &mut [f64; 2], h: &mut f64, d: f64| {
        let straight = d.min(SIDE_M);
        p[0] += straight * h.cos();
        p[1] += straight * h.sin();
        let arc = (d - SIDE_M).max(0.0);
        if arc > 0.0 {
            let a = arc / CORNER_R_M;
            // A right turn of angle a on radius R: the chord, then the heading.
            let chord = 2.0 * CORNER_R_M * (a / 2.0).sin();
            let dir = *h + a / 2.0;
            p[0] += chord * dir.cos();
            p[1] += chord * dir.sin();
            *h += a;
        }
    };
    for _ in 0..k as usize {
        advance(&mut p, &mut h, leg);
    }
    advance(&mut p, &mut h, along);
    (p, h)
}

/// A field error per cell of [`CELL_M`], drawn once per run (the same at every visit).
struct PathField {
    cells: std::collections::HashMap<(i64, i64), (u32, f64)>,
    normal: Normal<f64>,
}

impl PathField {
    fn cell(&mut self, p: [f64; 2], rng: &mut StdRng) -> (u32, f64) {
        let key = (
            (p[0] / CELL_M).floor() as i64,
            (p[1] / CELL_M).floor() as i64,
        );
        let next = self.cells.len() as u32;
        let normal = self.normal;
        *self
            .cells
            .entry(key)
            .or_insert_with(|| (next, normal.sample(rng)))
    }
}

struct Run {
    samples: Vec<[f64; 3]>,
    reference: Vec<f64>,
    cells: Vec<u32>,
    n_cells: usize,
}

fn run(laps: usize, seed: u64) -> Run {
    let mut rng = StdRng::seed_from_u64(seed);
    let heading0 = rng.random_range(0.0..std::f64::consts::TAU);
    let mut field = PathField {
        cells: Default::default(),
        normal: Normal::new(0.0, PATH_SIGMA_NT).unwrap(),
    };
    let noise = Normal::new(0.0, NOISE_NT).unwrap();
    let b = Vector3::from(FIELD_NED_NT);
    let lap_m = 4.0 * (SIDE_M + std::f64::consts::FRAC_PI_2 * CORNER_R_M);
    let n = (laps as f64 * lap_m / SPEED_MPS * RATE_HZ) as usize;
    let t = truth();
    let mut out = Run {
        samples: Vec::with_capacity(n),
        reference: Vec::with_capacity(n),
        cells: Vec::with_capacity(n),
        n_cells: 0,
    };
    for k in 0..n {
        let (p, h) = pose(k as f64 * SPEED_MPS / RATE_HZ, heading0);
        let (cell, delta) = field.cell(p, &mut rng);
        // The true field is |B| + δ long; the reference says |B|.
        let (s, c) = h.sin_cos();
        let body = Vector3::new(c * b.x + s * b.y, -s * b.x + c * b.y, b.z);
        let body = body * (1.0 + delta / b.norm());
        let m = t.distort(&body);
        out.samples
            .push([0, 1, 2].map(|i| m[i] + noise.sample(&mut rng)));
        out.reference.push(b.norm());
        out.cells.push(cell);
    }
    out.n_cells = field.cells.len();
    out
}

fn options() -> Options {
    Options {
        reference_sigma: ReferenceSigma::Absolute(93.0),
        inclination_rad: Some((-FIELD_NED_NT[2] / FIELD_NED_NT[0].hypot(FIELD_NED_NT[1])).atan()),
        // The time blocks judge the model, not the σ tested here (a field error of 20 nT
        // against 5 nT of noise fails their neighbour prediction).
        stability_blocks: 0,
        ..HMR2300.options(ModelChoice::Fixed(Model::Horizontal))
    }
}

/// The solver's input for `r`: its samples against the reference magnitude, constant noise.
fn input(r: &Run) -> Input<'_> {
    Input {
        samples: &r.samples,
        reference: Magnitudes::PerSample(&r.reference),
        sigma: Sigmas::Constant(NOISE_NT),
    }
}

/// The calibration without the path's term.
fn plain(input: &Input<'_>, o: &Options) -> Calibration {
    let mut scratch = vec![0.0; input.samples.len()];
    calibrate(input, o, &mut scratch).unwrap()
}

/// The calibration of `r`, and the same with the path's term.
fn solve(r: &Run) -> (Calibration, Calibration, PathReference) {
    let input = input(r);
    let o = options();
    let plain = plain(&input, &o);
    let mut with_path = plain;
    let mut cells = vec![PathCell::default(); r.n_cells];
    let p = path_reference_consider(&input, &o, &mut with_path, &r.cells, &mut cells)
        .unwrap()
        .expect("a run round a block visits many cells");
    (plain, with_path, p)
}

const RHO: usize = 6;

#[test]
fn the_path_term_makes_rho_s_sigma_cover_a_field_error_fixed_in_space() {
    let draws = 24;
    let (mut nees_plain, mut nees_path, mut sigma_p) = (0.0, 0.0, 0.0);
    for seed in 0..draws {
        let r = run(4, 1000 + seed);
        let (plain, path, p) = solve(&r);
        let e = path.params.misalignment_rad.x - truth().misalignment_rad.x;
        nees_plain += (e / plain.std[RHO]).powi(2) / draws as f64;
        nees_path += (e / path.std[RHO]).powi(2) / draws as f64;
        sigma_p += p.sigma / draws as f64;
    }
    eprintln!("rho NEES {nees_plain:.2} -> {nees_path:.2}, sigma_p {sigma_p:.1} nT");
    // The estimated σ of the path's error is the drawn one, less what the fit absorbs.
    assert!(
        (0.8 * PATH_SIGMA_NT..1.15 * PATH_SIGMA_NT).contains(&sigma_p),
        "sigma_p {sigma_p:.1} nT against {PATH_SIGMA_NT}"
    );
    // ρ's NEES over the draws: 1 when σ is honest (24 draws: 1 ± 0.3 for a Gaussian error).
    assert!(
        (0.4..2.0).contains(&nees_path),
        "rho NEES with the path term {nees_path:.2} (without: {nees_plain:.2})"
    );
    assert!(
        nees_plain > 4.0,
        "without the path term rho's sigma should be overconfident: NEES {nees_plain:.2}"
    );
}

#[test]
fn with_the_path_term_rho_s_sigma_stops_shrinking_with_laps() {
    let (mut short_plain, mut short_path, mut long_plain, mut long_path) = (0.0, 0.0, 0.0, 0.0);
    let seeds = 4;
    for seed in 0..seeds {
        let (p2, q2, _) = solve(&run(2, 2000 + seed));
        let (p8, q8, _) = solve(&run(8, 2000 + seed));
        short_plain += p2.std[RHO];
        short_path += q2.std[RHO];
        long_plain += p8.std[RHO];
        long_path += q8.std[RHO];
    }
    eprintln!(
        "rho sigma 8 laps / 2 laps: {:.3} -> {:.3}",
        long_plain / short_plain,
        long_path / short_path
    );
    // Four times the laps: the noise's σ halves, the field's error is the same at every lap.
    assert!(
        long_plain / short_plain < 0.7,
        "the solver's own sigma should shrink with laps: {:.3}",
        long_plain / short_plain
    );
    assert!(
        long_path / short_path > 0.85,
        "with the path term rho's sigma should keep its floor: 8 laps / 2 laps = {:.3}",
        long_path / short_path
    );
}

#[test]
fn one_place_adds_nothing_and_bad_cells_are_refused() {
    let r = run(2, 3000);
    let input = input(&r);
    let o = options();
    let mut cal = plain(&input, &o);
    let before = cal;
    let mut one = vec![PathCell::default(); 1];
    let zeros = vec![0u32; r.samples.len()];
    assert_eq!(
        path_reference_consider(&input, &o, &mut cal, &zeros, &mut one).unwrap(),
        None
    );
    assert_eq!(cal, before);
    // A cell number beyond the scratch, and cells of the wrong length: errors, no panic.
    let mut short = vec![PathCell::default(); 1];
    assert!(path_reference_consider(&input, &o, &mut cal, &r.cells, &mut short).is_err());
    let mut cells = vec![PathCell::default(); r.n_cells];
    assert!(path_reference_consider(&input, &o, &mut cal, &r.cells[1..], &mut cells).is_err());
    assert_eq!(cal, before);
}
