//! The time-block check's held-out prediction on a road (issue 10): a block's estimate
//! predicts its neighbour's magnitudes in spread and in level separately, the level within the
//! reference field's σ (the field changes from place to place along a road; each block's fit
//! pins the level to the field where it was taken), and a neighbour is a real one.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;
use crate::geomag::IGRF_LOCAL_SIGMA_NT;
use nalgebra::Rotation3;
use rand::SeedableRng;
use rand::rngs::StdRng;
use rand_distr::{Distribution, Normal};
use std::vec::Vec;

/// The field in the local frame (north, east, down), nT: 13 550 nT horizontal, as on the
/// project's street.
const B_NED: [f64; 3] = [13_550.0, 0.0, 18_000.0];
const NOISE_NT: f64 = 7.0;
const RATE_HZ: f64 = 20.0;
const DURATION_S: f64 = 300.0;
/// ρ of the truth (y axis toward x), 1°.
const RHO_RAD: f64 = 1.0 * core::f64::consts::PI / 180.0;
/// The local anomaly's magnitude changes by this much from one end of the road to the other.
const ANOMALY_CHANGE_NT: f64 = 25.0;

fn truth() -> CalibrationParams {
    CalibrationParams {
        bias: Vector3::new(-2_593.0, 261.7, -3_346.0),
        scale: Vector3::new(1.0, 0.985, 1.0),
        misalignment_rad: Vector3::new(RHO_RAD, 0.0, 0.0),
    }
}

/// Heading (rad) and position along the road (0 at one gate, 1 at the other) at `t` s: out
/// along the road heading north (0–100 s), a 180° turn at the far gate (100–120 s), back
/// (120–200 s), a 180° turn at the near gate (200–220 s), out again (220–300 s). With four
/// 75 s blocks, blocks 1 and 2 hold the turns (they alone determine the horizontal model).
fn path(t: f64) -> (f64, f64) {
    use core::f64::consts::PI;
    if t < 100.0 {
        (0.0, t / 100.0)
    } else if t < 120.0 {
        (PI * (t - 100.0) / 20.0, 1.0)
    } else if t < 200.0 {
        (PI, 1.0 - (t - 120.0) / 80.0)
    } else if t < 220.0 {
        (PI + PI * (t - 200.0) / 20.0, 0.0)
    } else {
        (0.0, (t - 220.0) / 80.0)
    }
}

/// The road run's samples: a level vehicle (±1° roll and pitch) along [`path`], the field's
/// magnitude `|B| + ANOMALY_CHANGE_NT · position`, white noise. From the run's midpoint on,
/// the sensor's calibration is `second` and the field's magnitude is raised by `jump_nt`.
fn road(second: &CalibrationParams, jump_nt: f64, seed: u64) -> Vec<[f64; 3]> {
    road_along(path, second, jump_nt, seed)
}

/// [`road`] along `path` (heading in rad and position along the road at `t` s).
fn road_along(
    path: fn(f64) -> (f64, f64),
    second: &CalibrationParams,
    jump_nt: f64,
    seed: u64,
) -> Vec<[f64; 3]> {
    let b = Vector3::from(B_NED);
    let mut rng = StdRng::seed_from_u64(seed);
    let white = Normal::new(0.0, NOISE_NT).unwrap();
    let n = (DURATION_S * RATE_HZ) as usize;
    (0..n)
        .map(|k| {
            let t = k as f64 / RATE_HZ;
            let (yaw, pos) = path(t);
            let roll = 1f64.to_radians() * (core::f64::consts::TAU * t / 23.0).sin();
            let pitch = 1f64.to_radians() * (core::f64::consts::TAU * t / 41.0 + 1.0).sin();
            let body_to_ned = Rotation3::from_euler_angles(roll, pitch, yaw);
            let late = t >= DURATION_S / 2.0;
            let level = b.norm() + ANOMALY_CHANGE_NT * pos + if late { jump_nt } else { 0.0 };
            let h = body_to_ned.inverse() * b * (level / b.norm());
            let cal = if late { *second } else { truth() };
            let m = cal.distort(&h);
            [0, 1, 2].map(|i| m[i] + white.sample(&mut rng))
        })
        .collect()
}

/// The CLI's magnetometer options: the HMR2300 prior, the IGRF's local σ, the inclination.
fn options(model: ModelChoice) -> Options {
    let b = Vector3::from(B_NED);
    Options {
        inclination_rad: Some(b.z.atan2(b.x.hypot(b.y))),
        reference_sigma: ReferenceSigma::Absolute(IGRF_LOCAL_SIGMA_NT),
        ..prior::HMR2300.options(model)
    }
}

fn solve(s: &[[f64; 3]], model: ModelChoice) -> Result<Calibration, CalibError> {
    let input = Input {
        samples: s,
        reference: Magnitudes::Constant(Vector3::from(B_NED).norm()),
        sigma: Sigmas::Constant(NOISE_NT),
    };
    let mut scratch = std::vec![0.0; s.len()];
    calibrate(&input, &options(model), &mut scratch)
}

// The solver's `Auto` takes the planar model first on these runs (the whole run's geometry
// supports it and no half determines it alone, so no block checks it); on a tilting vehicle
// the run calibration (adsim-io `engine::runcal`) drops the planar model and asks for
// `Fixed(Horizontal)`, whose time-block check is the decision these tests are about.

#[test]
fn a_road_whose_field_changes_along_the_path_keeps_the_horizontal_model() {
    let s = road(&truth(), 0.0, 11);
    let c = solve(&s, ModelChoice::Fixed(Model::Horizontal)).unwrap();
    assert_eq!(c.model, Model::Horizontal);
    assert!(c.stability.passed, "{:?}", c.stability);
    assert_eq!(c.stability.fitted, 2, "the two turns' blocks vote");
    // Block 1 (the far gate) predicts block 2 (the near gate): the level differs by the
    // anomaly's change between the places, a fraction of the reference σ (before the split
    // into spread and level, the plain rms of this prediction was 1.59× the fit's: refused).
    let st = c.stability;
    assert!(st.max_level_shift_sigmas > 0.0, "{st:?}");
    assert!(st.max_level_shift_sigmas < 0.5, "{st:?}");
    assert!(st.max_prediction_ratio < 1.25, "{st:?}");
    let z = (c.params.misalignment_rad.x - RHO_RAD) / c.std[Param::Rho.index()];
    assert!(
        z.abs() < 3.0,
        "rho {:.3} deg, {z:.2} sigma",
        c.params.misalignment_rad.x.to_degrees()
    );
    let z = (c.params.scale.y - truth().scale.y) / c.std[Param::ScaleY.index()];
    assert!(
        z.abs() < 3.0,
        "scale y {:.4}, {z:.2} sigma",
        c.params.scale.y
    );
}

/// The horizontal model of `s`, refused by the time blocks.
fn horizontal_unstable(s: &[[f64; 3]]) -> Stability {
    match solve(s, ModelChoice::Fixed(Model::Horizontal)) {
        Err(e @ CalibError::Unstable { .. }) => {
            assert!(e.to_string().contains("time blocks"), "{e}");
            match e {
                CalibError::Unstable { stability, .. } => stability,
                _ => unreachable!(),
            }
        }
        other => panic!("expected Unstable, got {other:?}"),
    }
}

#[test]
fn a_scale_change_between_the_halves_is_still_refused() {
    // Scale y 1 % larger from the midpoint on (soft iron moved): the ellipse's shape b/a
    // changes, and the turn of block 2 shows it in the spread of its residuals under block 1's
    // estimate. (A change of a held scale, a, is common to every block's fit and the whole
    // run's: the held-out comparison sees only its level, which is below the reference σ.)
    let changed = CalibrationParams {
        scale: Vector3::new(1.0, 0.995, 1.0),
        ..truth()
    };
    let st = horizontal_unstable(&road(&changed, 0.0, 12));
    assert!(st.max_prediction_ratio > 1.5, "{st:?}");
    // Beyond what the predicting block's own estimation error explains (the decision).
    assert!(st.max_prediction_excess > 1.5, "{st:?}");
    assert!(
        st.max_prediction_excess <= st.max_prediction_ratio,
        "{st:?}"
    );
}

#[test]
fn a_level_jump_beyond_the_reference_sigma_is_still_refused() {
    // The field's magnitude 5 reference σ higher from the midpoint on: more than the
    // reference field's own error explains between the places of two neighbouring blocks.
    let st = horizontal_unstable(&road(&truth(), 5.0 * IGRF_LOCAL_SIGMA_NT, 13));
    assert!(st.max_level_shift_sigmas > 4.0, "{st:?}");
    assert!(st.max_prediction_ratio <= 1.5, "a pure level: {st:?}");
}

// One turn (issue 10, the block check's fix 2): a vehicle's heading geometry is in its turns,
// which are short. A run with one turn has it inside one block of every split, so no split
// has two voters; the turn's block is then judged by whether its estimate predicts every
// other block (held-out, in spread and level) and agrees with the whole run's fit, not by
// where the block boundaries fell (on the street, 120 s runs, whose turn straddles the
// halves' boundary, were accepted unchecked while 300 s runs, whose turn sits inside a
// quarter, were refused). The road bends gently after the turn (±15°): on a dead-straight
// road either side of one 20 s turn in 300 s this synthetic run's whole geometry already
// fails the solver's geometry test (ρ to 0.011 rad at the 1e-4 resolution, against 0.005),
// so the block check would not be reached; the bends are also what lets the held-out
// prediction see a wrong ellipse on the rest of the run.

/// The project's street runs south-east out and north-west back (heading 135°, where a
/// change of the y scale shows most over small heading changes).
const ROAD_HEADING_RAD: f64 = 135.0 * core::f64::consts::PI / 180.0;

/// One 180° turn: out along the road (0–100 s), the turn at the far end (100–120 s), back
/// for the rest of the run (120–300 s; [`road_along`]'s change comes at 150 s), the road
/// bending ±15° (period 37 s) on the way back: far too little heading for a block to
/// determine the ellipse's shape, enough to show a wrong one in the spread of the residual.
/// With four 75 s blocks the turn lies inside block 1, with three inside block 1, with halves
/// inside the first half.
fn one_turn_path(t: f64) -> (f64, f64) {
    use core::f64::consts::{PI, TAU};
    if t < 100.0 {
        (ROAD_HEADING_RAD, t / 100.0)
    } else if t < 120.0 {
        (ROAD_HEADING_RAD + PI * (t - 100.0) / 20.0, 1.0)
    } else {
        let bend = 15f64.to_radians() * (TAU * (t - 120.0) / 37.0).sin();
        (ROAD_HEADING_RAD + PI + bend, 1.0 - (t - 120.0) / 180.0)
    }
}

#[test]
fn a_road_with_one_turn_keeps_the_horizontal_model() {
    // The turn's estimate predicts the rest of the run in spread (the bends: nothing but
    // noise) and in level (the anomaly's 25 nT change, a fraction of the reference σ), and
    // agrees with the whole run's fit.
    let c = solve(
        &road_along(one_turn_path, &truth(), 0.0, 21),
        ModelChoice::Fixed(Model::Horizontal),
    )
    .unwrap();
    assert_eq!(c.model, Model::Horizontal);
    let st = c.stability;
    assert!(st.passed, "{st:?}");
    assert!(st.one_stretch, "{st:?}");
    // Only the turn's quarter determines the model: the rule before this change refused it
    // (support in a block shorter than a half).
    assert_eq!((st.blocks, st.fitted), (4, 1), "{st:?}");
    assert!(st.max_prediction_ratio < 1.25, "{st:?}");
    assert!(st.max_level_shift_sigmas < 0.5, "{st:?}");
    assert!(st.max_disagreement_sigmas < 2.0, "{st:?}");
    for (p, truth) in [(Param::Rho, RHO_RAD), (Param::ScaleY, truth().scale.y)] {
        let z = (c.params.to_array()[p.index()] - truth) / c.std[p.index()];
        assert!(z.abs() < 3.0, "{}: {z:.2} sigma", p.name());
    }
}

/// The horizontal model of `s` refused as a one-stretch support whose estimate does not hold
/// for the rest of the run.
fn one_stretch_refused(s: &[[f64; 3]]) -> Stability {
    let st = horizontal_unstable(s);
    assert!(st.one_stretch, "{st:?}");
    let e = solve(s, ModelChoice::Fixed(Model::Horizontal)).unwrap_err();
    assert!(e.to_string().contains("one stretch"), "{e}");
    st
}

#[test]
fn a_sensor_that_changes_after_its_one_turn_is_refused() {
    // Scale y 1 % larger from 150 s on (after the turn: soft iron moved): the turn's estimate
    // is wrong for the rest of the run, and the road's bends show it in the spread of the
    // residual there (0.01 · H² sin 2ψ / |B| ≈ 80 nT per rad of heading at 135°: ±20 nT over
    // the ±15° bends, against 7 nT of noise).
    let changed = CalibrationParams {
        scale: Vector3::new(1.0, 0.995, 1.0),
        ..truth()
    };
    let st = one_stretch_refused(&road_along(one_turn_path, &changed, 0.0, 23));
    assert!(st.max_prediction_ratio > 1.5, "{st:?}");
    // The turn's estimate is well determined: its own error explains little of that.
    assert!(st.max_prediction_excess > 1.5, "{st:?}");
    assert!(
        st.max_prediction_excess <= st.max_prediction_ratio,
        "{st:?}"
    );
}

#[test]
fn a_level_jump_after_the_one_turn_is_refused() {
    // The field's magnitude 5 reference σ higher from 150 s on: beyond what the reference
    // field's own error explains between two places of the run. With the HMR2300 prior the
    // whole run's fit already comes out implausible (it bends ρ 5.5 prior σ to follow the
    // jump on the road's one heading); without the prior's refusal (bare ML, Python's
    // `map_prior=False`) the turn's estimate shows the jump as a level on the other blocks.
    let s = road_along(one_turn_path, &truth(), 5.0 * IGRF_LOCAL_SIGMA_NT, 24);
    assert!(matches!(
        solve(&s, ModelChoice::Fixed(Model::Horizontal)),
        Err(CalibError::OutsidePrior { .. })
    ));
    let input = Input {
        samples: &s,
        reference: Magnitudes::Constant(Vector3::from(B_NED).norm()),
        sigma: Sigmas::Constant(NOISE_NT),
    };
    let bare_ml = Options {
        map_prior: false,
        ..options(ModelChoice::Fixed(Model::Horizontal))
    };
    let mut scratch = std::vec![0.0; s.len()];
    match calibrate(&input, &bare_ml, &mut scratch) {
        Err(e @ CalibError::Unstable { stability, .. }) => {
            assert!(stability.one_stretch, "{stability:?}");
            assert!(stability.max_level_shift_sigmas > 4.0, "{stability:?}");
            assert!(e.to_string().contains("one stretch"), "{e}");
        }
        other => panic!("expected Unstable, got {other:?}"),
    }
}
