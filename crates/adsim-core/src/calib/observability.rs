//! Observability at the solution (docs/calibration.md §2.4, §4 item 3): the Fisher matrix of
//! all nine parameters, its condition, per-parameter Cramér–Rao σ, and the parameter
//! combinations the data cannot determine, named ("bias z ↔ scale z", "bias x ↔ λ").
//!
//! The analysis is done on the dimensionless parameters (bias divided by the mean reference
//! magnitude H̄; scale factors and angles as they are), so that eigenvectors mix comparable
//! quantities. A direction `v` is *unobservable* when the data determine it worse than
//! `support_ratio ×` its prior σ.

use core::fmt;

use nalgebra::{SMatrix, SymmetricEigen};

use super::model::Param;
use super::refine::Mat10;
use crate::float;

/// One parameter combination the data do not determine.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Combination {
    /// The largest components of the (unit, dimensionless) eigenvector, largest first; only the
    /// first `len` are meaningful.
    pub terms: [(Param, f64); 3],
    /// How many of `terms` are used.
    pub len: usize,
    /// The standard deviation of the combination (dimensionless; bias in units of H̄);
    /// infinite when exactly unobservable.
    pub std: f64,
}

impl Combination {
    /// The terms in use.
    pub fn terms(&self) -> &[(Param, f64)] {
        &self.terms[..self.len]
    }
}

impl fmt::Display for Combination {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        for (i, (p, _)) in self.terms().iter().enumerate() {
            if i > 0 {
                f.write_str(" ↔ ")?;
            }
            f.write_str(p.name())?;
        }
        Ok(())
    }
}

/// The observability report of the full 9-parameter model at the solution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Observability {
    /// Condition number of the dimensionless Fisher matrix (infinite if singular).
    pub condition: f64,
    /// Numerical rank of the Fisher matrix (9 when everything is observable).
    pub rank: usize,
    /// Cramér–Rao σ of each parameter if all nine were estimated (data units; rad for the
    /// angles), including the variance factor; infinite where unobservable.
    pub crb_std: [f64; 9],
    /// Unobservable combinations; the first `unobservable_len` are used.
    pub unobservable: [Option<Combination>; 9],
    /// How many unobservable combinations there are.
    pub unobservable_len: usize,
    /// Eigenvalues of the covariance of the calibrated field's unit directions, ascending
    /// (1/3 each for a full sphere; ≈ 0 for the smallest when the directions sweep a cone or a
    /// plane, as yaw-only motion does).
    pub direction_spread: [f64; 3],
}

impl Observability {
    /// The unobservable combinations.
    pub fn unobservable(&self) -> impl Iterator<Item = &Combination> {
        self.unobservable
            .iter()
            .take(self.unobservable_len)
            .flatten()
    }
}

/// Eigenvalues below `λ_max ×` this count towards a lower numerical rank.
const RANK_TOLERANCE: f64 = 1e-12;
/// A component of a unit eigenvector at least this large is named in the combination.
const NAMED_COMPONENT: f64 = 0.25;

/// Builds the report from the 9×9 block of the information matrix (inverse covariance),
/// the mean reference `h_bar`, the dimensionless prior σ and the support ratio. Parameters
/// marked `held` are taken as known (the report of a refused smaller model: its combinations
/// only); their `crb_std` is their prior σ.
pub(crate) fn analyse(
    information: &Mat10,
    h_bar: f64,
    prior_dimensionless: &[f64; 9],
    support_ratio: f64,
    direction_spread: [f64; 3],
    held: &[bool; 9],
) -> Observability {
    let mut f = SMatrix::<f64, 9, 9>::zeros();
    let d = |i: usize| if i < 3 { h_bar } else { 1.0 };
    for i in 0..9 {
        for j in 0..9 {
            if !held[i] && !held[j] {
                f[(i, j)] = information[(i, j)] * d(i) * d(j);
            }
        }
    }
    // A held parameter is known: as well determined as the best-determined direction, so that
    // it neither counts towards the rank deficit nor mixes into the named combinations.
    let known = (0..9)
        .filter(|&i| !held[i])
        .map(|i| f[(i, i)])
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max)
        .max(1.0);
    for i in 0..9 {
        if held[i] {
            f[(i, i)] = known;
        }
    }
    let mut crb_std = [f64::INFINITY; 9];
    let mut unobservable = [None; 9];
    let mut unobservable_len = 0;
    if f.iter().any(|v| !v.is_finite()) {
        return Observability {
            condition: f64::INFINITY,
            rank: 0,
            crb_std,
            unobservable,
            unobservable_len,
            direction_spread,
        };
    }
    let eig = SymmetricEigen::new(f);
    let lmax = eig.eigenvalues.iter().copied().fold(0.0f64, f64::max);
    let lmin = eig
        .eigenvalues
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    let tiny = lmax * RANK_TOLERANCE;
    let rank = eig.eigenvalues.iter().filter(|&&l| l > tiny).count();
    let condition = if lmin > tiny && lmin > 0.0 {
        lmax / lmin
    } else {
        f64::INFINITY
    };
    let mut var = [0.0f64; 9];
    // Order eigenpairs by ascending eigenvalue so the worst combinations come first.
    let mut order = [0usize, 1, 2, 3, 4, 5, 6, 7, 8];
    order.sort_unstable_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    for &k in &order {
        let l = eig.eigenvalues[k];
        let v = eig.eigenvectors.column(k);
        for i in 0..9 {
            let vi2 = v[i] * v[i];
            if l > tiny {
                var[i] += vi2 / l;
            } else if vi2 > 1e-12 {
                var[i] = f64::INFINITY;
            }
        }
        let std = if l > tiny {
            1.0 / float::sqrt(l)
        } else {
            f64::INFINITY
        };
        let prior = float::sqrt(
            (0..9)
                .map(|i| v[i] * v[i] * prior_dimensionless[i] * prior_dimensionless[i])
                .sum::<f64>(),
        );
        let held_weight: f64 = (0..9).filter(|&i| held[i]).map(|i| v[i] * v[i]).sum();
        if held_weight < 0.5 && std > support_ratio * prior && unobservable_len < 9 {
            let mut idx = [0usize, 1, 2, 3, 4, 5, 6, 7, 8];
            idx.sort_unstable_by(|&a, &b| v[b].abs().total_cmp(&v[a].abs()));
            let mut terms = [(Param::BiasX, 0.0); 3];
            let mut len = 0;
            for &i in idx.iter().take(3) {
                if (len == 0 || v[i].abs() >= NAMED_COMPONENT)
                    && let Some(p) = Param::from_index(i)
                {
                    terms[len] = (p, v[i]);
                    len += 1;
                }
            }
            unobservable[unobservable_len] = Some(Combination { terms, len, std });
            unobservable_len += 1;
        }
    }
    for i in 0..9 {
        crb_std[i] = if held[i] {
            prior_dimensionless[i] * d(i)
        } else {
            float::sqrt(var[i]) * d(i)
        };
    }
    Observability {
        condition,
        rank,
        crb_std,
        unobservable,
        unobservable_len,
        direction_spread,
    }
}
