//! The reference magnitude's error that changes along a vehicle's path, as a consider term.
//!
//! The local field differs from IGRF not only by a constant (the shared reference σ) but also
//! from place to place along a road (crustal fields, buildings, pipes: tens of nT over tens of
//! metres). A vehicle that drives the same circuit again and again meets the same error at the
//! same place, and always with the same heading there, so to the magnitude fit it is a function
//! of heading: the part of it that looks like a calibration (the harmonics of heading that the
//! bias, the scale factors and ρ make) is absorbed into the parameters, and no number of laps
//! averages it out. On a block the ellipse's shape is determined by the four corners alone (the
//! straights give four headings 90° apart, where `cos 2θ` and `sin 2θ` are collinear), so the
//! field at four places sets ρ: `street-dynamic` runs had ρ 4–22σ off at 380 and 1200 s, with
//! the error the same at both lengths and gone with the true |B| as the reference. Neither the
//! time batches' score scatter (every batch holds the same laps) nor the time blocks' check
//! (each block the same geometry) can see it.
//!
//! The model: the reference error is a zero-mean field whose values in different cells of the
//! path (the caller's partition of the positions, [`path_reference_consider`]'s `cells`) are
//! independent with variance `σ_p²`, the same at every visit of a cell. Its effect on the
//! estimate is `Δp = A⁻¹ Σ_k ω_k J_k δ_k` (`A` the solution's information with the MAP prior,
//! `ω_k J_k` a sample's weighted Jacobian row, `δ_k` its reference error), so its covariance is
//! `σ_p² A⁻¹ (Σ_c s_c s_cᵀ) A⁻¹` with `s_c = Σ_{k∈c} ω_k J_k`: all visits of a cell add up
//! before they are squared, and the term does not shrink with laps. `σ_p²` is estimated from
//! the data: the autocovariance of the residuals at a lag of [`PATH_LAG_SAMPLES`] samples, which
//! the white measurement noise does not reach and a field that changes over metres keeps
//! almost whole, divided by the share of the field's variance the fit leaves in the residual
//! (its leverage on the cells; on street-dynamic about 0.87: the fit absorbs the part that
//! looks like a calibration, which is what the consider term is about). Anything else slow in the
//! residual (a held parameter's error under the vehicle's tilt) is counted with it, which errs
//! on the side of a larger σ. A run at one place (a table) has one cell: nothing is added (its
//! reference error is the constant one, already carried).

use super::refine::{Mat10, NP, Problem, ResidualKind, Vec10};
use super::{CalibError, Calibration, Input, Model, Options, sigma};
use crate::float;

/// The residuals' lag (samples) at which the path's reference error is estimated: beyond the
/// sample-to-sample correlation a sensor's own filter may give its noise (an averaging or
/// anti-alias filter over a sample or two), well within the time a vehicle takes to cross a
/// field's change (40 ms at 50 Hz: half a metre at a car's 43 km/h).
pub const PATH_LAG_SAMPLES: usize = 2;

/// A residual beyond this many scaled σ counts at it in the lag covariance (a passing truck, a
/// switched motor: an outlier the robust fit gives little weight).
pub const PATH_CLIP_Z: f64 = 4.0;

/// One cell's sums in [`path_reference_consider`] (caller-owned scratch, one per cell).
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PathCell {
    /// `Σ ω_k J_k` over the cell's samples (the estimated parameters' columns).
    pub weighted: [f64; 9],
    /// `Σ J_k`, for the fit's leverage on the cell.
    pub plain: [f64; 9],
    /// Samples in the cell.
    pub samples: usize,
}

/// What [`path_reference_consider`] found and added.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PathReference {
    /// The estimated σ of the reference error along the path, `σ_p` (data unit).
    pub sigma: f64,
    /// Cells of the path that hold at least one sample.
    pub cells: usize,
    /// Each parameter's σ before the term was added (the calibration's `std` holds the σ
    /// after).
    pub std_before: [f64; 9],
}

/// Adds the path's reference error to `cal`'s covariance (module doc): `cells[k]` is the cell
/// of sample `k` of `input` (the same input `cal` was fitted on, with the same `options`), a
/// number below `cell_sums.len()`; `cell_sums` is scratch (overwritten).
///
/// Returns `None`, leaving `cal` as it was, when nothing can be added: the planar model (its
/// residual is the horizontal magnitude), nothing estimated, fewer than two cells visited, or
/// an information matrix that does not invert. With no positive lag covariance the term is
/// zero (`sigma` 0).
pub fn path_reference_consider(
    input: &Input<'_>,
    options: &Options,
    cal: &mut Calibration,
    cells: &[u32],
    cell_sums: &mut [PathCell],
) -> Result<Option<PathReference>, CalibError> {
    let n = input.samples.len();
    if cells.len() != n {
        return Err(CalibError::LengthMismatch {
            what: "path cells",
            got: cells.len(),
            expected: n,
        });
    }
    if cells.iter().any(|&c| c as usize >= cell_sums.len()) {
        return Err(CalibError::InvalidOption {
            what: "path cells: every cell number must be below the scratch's length",
        });
    }
    let estimated = cal.estimated;
    let vf = cal.variance_factor;
    if cal.model == Model::Planar || !estimated.iter().any(|e| *e) || !(vf > 0.0 && vf.is_finite())
    {
        return Ok(None);
    }
    cell_sums.iter_mut().for_each(|s| *s = PathCell::default());
    let scale = float::sqrt(vf);
    let known = input.sigma.is_known();
    let noise_bias_sigma = if options.correct_noise_bias {
        if known { 1.0 } else { scale }
    } else {
        0.0
    };
    let problem = Problem {
        samples: input.samples,
        reference: input.reference,
        sigma: input.sigma,
        kind: ResidualKind::Full3,
        reference_sigma: options.reference_sigma,
        stride: 1,
    };
    let loss = options.robust;
    let mut information = Mat10::zeros();
    // `Σ J Jᵀ` unweighted, for the leverage's second-order term.
    let mut plain_normal = Mat10::zeros();
    let (mut visited, mut used) = (0usize, 0usize);
    // The lag covariance of the residuals clipped at `PATH_CLIP_Z` scaled σ: not at the robust
    // loss's threshold, which the field's own change along the path passes (the scale `s` is
    // the residuals' spread, of which that change is most), only a gross outlier's.
    let mut ring = [(usize::MAX, 0.0f64); PATH_LAG_SAMPLES];
    let (mut pairs, mut sum_uv, mut sum_u, mut sum_v) = (0usize, 0.0f64, 0.0f64, 0.0f64);
    problem.for_each_sample(&cal.params, noise_bias_sigma, |k, r, sigma_eff, jac| {
        let se = sigma_eff * scale;
        if !(se > 0.0) || !se.is_finite() || !r.is_finite() {
            return;
        }
        let z = r / se;
        let omega = loss.weight(z) / (se * se);
        let u = z.clamp(-PATH_CLIP_Z, PATH_CLIP_Z) * se;
        let slot = k % PATH_LAG_SAMPLES;
        let (k_prev, u_prev) = ring[slot];
        if k_prev != usize::MAX && k_prev + PATH_LAG_SAMPLES == k {
            pairs += 1;
            sum_uv += u * u_prev;
            sum_u += u;
            sum_v += u_prev;
        }
        ring[slot] = (k, u);
        if !(omega > 0.0) {
            return;
        }
        used += 1;
        for i in 0..9 {
            if !estimated[i] {
                continue;
            }
            for j in 0..9 {
                if estimated[j] {
                    information[(i, j)] += omega * jac[i] * jac[j];
                    plain_normal[(i, j)] += jac[i] * jac[j];
                }
            }
        }
        let s = &mut cell_sums[cells[k] as usize];
        if s.samples == 0 {
            visited += 1;
        }
        s.samples += 1;
        for i in 0..9 {
            if estimated[i] {
                s.weighted[i] += omega * jac[i];
                s.plain[i] += jac[i];
            }
        }
    });
    if visited < 2 || pairs < 2 {
        return Ok(None);
    }
    if options.map_prior {
        let pr = &options.priors;
        let bias_std = pr.bias_std.unwrap_or(0.1 * cal.reference_mean);
        for i in 0..9 {
            if estimated[i] {
                let s = match i {
                    0..=2 => bias_std,
                    3..=5 => pr.scale_std,
                    _ => pr.misalignment_std_rad,
                };
                information[(i, i)] += 1.0 / (s * s);
            }
        }
    }
    let mut mask = [false; NP];
    mask[..9].copy_from_slice(&estimated);
    let Some(a_inv) = sigma::inverse_block(&information, &mask) else {
        return Ok(None);
    };
    let m = pairs as f64;
    let lag_cov = sum_uv / m - (sum_u / m) * (sum_v / m);
    // `M = Σ_c s_c s_cᵀ`, and the fit's leverage on the cells: under the model the residual is
    // `(I − H)δ`, so its correlated part has `E Σ r² = σ_p² (N − 2 tr(HC) + tr(HCHᵀ))` (`H`
    // the hat matrix, `C` the same-cell indicator): `tr(HC) = Σ_c t_cᵀA⁻¹s_c` (`t_c = Σ J`),
    // `tr(HCHᵀ) = Σ_c s_cᵀA⁻¹(Σ J Jᵀ)A⁻¹s_c`. The fit absorbs the part of the field that looks
    // like a calibration; dividing by the rest gives `σ_p²` unbiased, as `N − p` does a
    // residual variance.
    let vec = |a: &[f64; 9]| Vec10::from_fn(|i, _| if i < 9 { a[i] } else { 0.0 });
    // `A⁻¹ M A⁻¹` as `Σ_c (A⁻¹s_c)(A⁻¹s_c)ᵀ`: positive semi-definite however `A⁻¹` rounds (the
    // product of three matrices of an ill-conditioned `A` gave a diagonal below zero, a σ of 0,
    // found by the calib fuzz target: fuzz/corpus/calib/regress-path-sigma-zero).
    let mut consider = Mat10::zeros();
    let (mut tr_hc, mut tr_hch) = (0.0f64, 0.0f64);
    for c in cell_sums.iter().filter(|c| c.samples > 0) {
        let s = vec(&c.weighted);
        let t = vec(&c.plain);
        let ais = a_inv * s;
        consider += ais * ais.transpose();
        tr_hc += t.dot(&ais);
        tr_hch += ais.dot(&(plain_normal * ais));
    }
    // At most a factor 2: where the fit would absorb more than half of the field's variance,
    // the cells hardly over-determine it and the correction is no longer an estimate.
    let n_used = used as f64;
    let kept = (n_used - 2.0 * tr_hc + tr_hch).clamp(0.5 * n_used, n_used);
    let var = if lag_cov.is_finite() && kept > 0.0 {
        lag_cov.max(0.0) * n_used / kept
    } else {
        0.0
    };
    let std_before = cal.std;
    if var > 0.0 {
        let added = consider * var;
        // All or nothing: a part of a positive semi-definite term is not one.
        let finite = (0..9)
            .all(|i| (0..9).all(|j| !(estimated[i] && estimated[j]) || added[(i, j)].is_finite()));
        for i in 0..9 {
            for j in 0..9 {
                if finite && estimated[i] && estimated[j] {
                    cal.covariance[(i, j)] += 0.5 * (added[(i, j)] + added[(j, i)]);
                }
            }
        }
        for i in 0..9 {
            cal.std[i] = float::sqrt(cal.covariance[(i, i)].max(0.0));
        }
    }
    Ok(Some(PathReference {
        sigma: float::sqrt(var),
        cells: visited,
        std_before,
    }))
}
