//! The sensor error model of docs/calibration.md §1.1: `m = S·T·h + o`, and its inverse.
//!
//! `S = diag(a, b, c)` holds the scale factors, `o` the bias, and the lower-triangular `T` the
//! non-orthogonality angles ρ (y toward x), φ (z toward y) and λ (z toward x); every row of `T` is
//! the unit direction of one sensor axis in an orthonormal frame whose x axis is the sensor x axis
//! and whose x–y plane holds the sensor y axis.

use core::fmt;

use crate::float;
use crate::math::{Matrix3, Vector3};

/// The nine calibration parameters, in the order used by every covariance of this module:
/// bias x, y, z; scale x, y, z; misalignment ρ, φ, λ.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CalibrationParams {
    /// Bias (hard iron plus sensor offset) `o`, in the data's unit.
    pub bias: Vector3<f64>,
    /// Scale factors `(a, b, c)`, dimensionless.
    pub scale: Vector3<f64>,
    /// Non-orthogonality angles `(ρ, φ, λ)` of docs/calibration.md §1.1, rad.
    pub misalignment_rad: Vector3<f64>,
}

/// Which parameter a covariance row or a diagnostic is about (index order of [`CalibrationParams`]).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Param {
    /// Bias x.
    BiasX,
    /// Bias y.
    BiasY,
    /// Bias z.
    BiasZ,
    /// Scale factor x (a).
    ScaleX,
    /// Scale factor y (b).
    ScaleY,
    /// Scale factor z (c).
    ScaleZ,
    /// Non-orthogonality ρ: y axis toward x.
    Rho,
    /// Non-orthogonality φ: z axis toward y.
    Phi,
    /// Non-orthogonality λ: z axis toward x.
    Lambda,
}

impl Param {
    /// All nine, in index order.
    pub const ALL: [Param; 9] = [
        Param::BiasX,
        Param::BiasY,
        Param::BiasZ,
        Param::ScaleX,
        Param::ScaleY,
        Param::ScaleZ,
        Param::Rho,
        Param::Phi,
        Param::Lambda,
    ];

    /// The index in the 9-vector.
    pub const fn index(self) -> usize {
        self as usize
    }

    /// The parameter at `index` (0..9).
    pub fn from_index(index: usize) -> Option<Param> {
        Param::ALL.get(index).copied()
    }

    /// Its name in reports: "bias x", "scale z", "ρ", "φ", "λ".
    pub const fn name(self) -> &'static str {
        match self {
            Param::BiasX => "bias x",
            Param::BiasY => "bias y",
            Param::BiasZ => "bias z",
            Param::ScaleX => "scale x",
            Param::ScaleY => "scale y",
            Param::ScaleZ => "scale z",
            Param::Rho => "ρ",
            Param::Phi => "φ",
            Param::Lambda => "λ",
        }
    }
}

impl fmt::Display for Param {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// The calibration models the solver can fit (docs/calibration.md §4 item 4).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Model {
    /// All nine parameters.
    Full,
    /// Bias and the three scale factors; angles held.
    Scale,
    /// Bias only; scale factors and angles held.
    Bias,
    /// The 2-axis horizontal model for yaw-only motion: bias x, y, scales a, b and ρ from the
    /// horizontal components; bias z follows from the mean vertical reading; c, φ, λ held.
    Planar,
    /// The horizontal shape on the 3-axis magnitude: bias x, y, z, the scale factor b of y
    /// relative to x and ρ; a, c, φ, λ held. What a vehicle that turns about a near-vertical
    /// axis determines when it also tilts (a road's grades and camber), where the planar model's
    /// horizontal residual takes the leak of the vertical field: turning, the horizontal field
    /// draws an ellipse whose shape (b/a, ρ) and centre the data fix, while the common
    /// horizontal scale trades against bias z (held a, carried in σ).
    Horizontal,
}

impl Model {
    /// The name used in files and on the command line: `full`, `scale`, `bias`, `planar`,
    /// `horizontal`.
    pub const fn name(self) -> &'static str {
        match self {
            Model::Full => "full",
            Model::Scale => "scale",
            Model::Bias => "bias",
            Model::Planar => "planar",
            Model::Horizontal => "horizontal",
        }
    }

    /// Parses [`Model::name`].
    pub fn from_name(name: &str) -> Option<Model> {
        match name {
            "full" => Some(Model::Full),
            "scale" => Some(Model::Scale),
            "bias" => Some(Model::Bias),
            "planar" => Some(Model::Planar),
            "horizontal" => Some(Model::Horizontal),
            _ => None,
        }
    }

    /// Which of the nine parameters this model estimates.
    pub const fn estimated(self) -> [bool; 9] {
        match self {
            Model::Full => [true; 9],
            Model::Scale => [true, true, true, true, true, true, false, false, false],
            Model::Bias => [true, true, true, false, false, false, false, false, false],
            Model::Planar => [true, true, true, true, true, false, true, false, false],
            Model::Horizontal => [true, true, true, false, true, false, true, false, false],
        }
    }
}

impl fmt::Display for Model {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl Default for CalibrationParams {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl CalibrationParams {
    /// No bias, unit scale factors, orthogonal axes.
    pub const IDENTITY: Self = CalibrationParams {
        bias: Vector3::new(0.0, 0.0, 0.0),
        scale: Vector3::new(1.0, 1.0, 1.0),
        misalignment_rad: Vector3::new(0.0, 0.0, 0.0),
    };

    /// From the 9-vector (bias xyz, scale xyz, ρ φ λ).
    pub fn from_array(p: [f64; 9]) -> Self {
        CalibrationParams {
            bias: Vector3::new(p[0], p[1], p[2]),
            scale: Vector3::new(p[3], p[4], p[5]),
            misalignment_rad: Vector3::new(p[6], p[7], p[8]),
        }
    }

    /// The 9-vector (bias xyz, scale xyz, ρ φ λ).
    pub fn to_array(&self) -> [f64; 9] {
        let (o, s, t) = (self.bias, self.scale, self.misalignment_rad);
        [o.x, o.y, o.z, s.x, s.y, s.z, t.x, t.y, t.z]
    }

    /// True if every parameter is finite, the scale factors are positive and the angles are
    /// within ±π/2 (so that `T` is invertible).
    pub fn is_valid(&self) -> bool {
        let p = self.to_array();
        p.iter().all(|v| v.is_finite())
            && p[3] > 0.0
            && p[4] > 0.0
            && p[5] > 0.0
            && p[6..9]
                .iter()
                .all(|a| a.abs() < core::f64::consts::FRAC_PI_2)
    }

    /// `T` of docs/calibration.md §1.1 (rows: unit directions of the sensor axes).
    pub fn misalignment_matrix(&self) -> Matrix3<f64> {
        Shape::new(self).t
    }

    /// `L = S·T`, the lower-triangular forward matrix (`m = L·h + o`).
    pub fn forward_matrix(&self) -> Matrix3<f64> {
        Shape::new(self).l
    }

    /// `K = L⁻¹ = T⁻¹S⁻¹`, the lower-triangular compensation matrix (`h = K·(m − o)`).
    pub fn compensation_matrix(&self) -> Matrix3<f64> {
        let s = Shape::new(self);
        let mut k = Matrix3::zeros();
        for j in 0..3 {
            let mut e = [0.0; 3];
            e[j] = 1.0;
            let col = s.solve_lower(e);
            for i in 0..3 {
                k[(i, j)] = col[i];
            }
        }
        k
    }

    /// The calibrated field `h = T⁻¹S⁻¹(m − o)` of a raw measurement.
    pub fn correct(&self, measured: &Vector3<f64>) -> Vector3<f64> {
        let s = Shape::new(self);
        let d = measured - self.bias;
        let h = s.solve_lower([d.x, d.y, d.z]);
        Vector3::new(h[0], h[1], h[2])
    }

    /// The raw measurement `m = S·T·h + o` of a true field.
    pub fn distort(&self, true_field: &Vector3<f64>) -> Vector3<f64> {
        Shape::new(self).l * true_field + self.bias
    }

    /// Corrects a batch in place of `out` (`out.len()` must equal `measured.len()`; extra
    /// entries of the longer slice are left alone).
    pub fn correct_all(&self, measured: &[[f64; 3]], out: &mut [[f64; 3]]) {
        let s = Shape::new(self);
        let o = self.bias;
        for (m, h) in measured.iter().zip(out.iter_mut()) {
            *h = s.solve_lower([m[0] - o.x, m[1] - o.y, m[2] - o.z]);
        }
    }
}

/// The shape part (`L`, `T` and their trigonometry) precomputed once per parameter set.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Shape {
    pub l: Matrix3<f64>,
    pub t: Matrix3<f64>,
    pub sin_rho: f64,
    pub cos_rho: f64,
    pub sin_phi: f64,
    pub cos_phi: f64,
    pub sin_lambda: f64,
    pub cos_lambda: f64,
    /// Reciprocals of the diagonal of `L` (the substitutions multiply instead of divide).
    pub inv_diag: [f64; 3],
}

impl Shape {
    pub fn new(p: &CalibrationParams) -> Shape {
        let (sin_rho, cos_rho) = float::sin_cos(p.misalignment_rad.x);
        let (sin_phi, cos_phi) = float::sin_cos(p.misalignment_rad.y);
        let (sin_lambda, cos_lambda) = float::sin_cos(p.misalignment_rad.z);
        #[rustfmt::skip]
        let t = Matrix3::new(
            1.0, 0.0, 0.0,
            sin_rho, cos_rho, 0.0,
            sin_lambda, sin_phi * cos_lambda, cos_phi * cos_lambda,
        );
        let s = p.scale;
        #[rustfmt::skip]
        let l = Matrix3::new(
            s.x, 0.0, 0.0,
            s.y * t[(1, 0)], s.y * t[(1, 1)], 0.0,
            s.z * t[(2, 0)], s.z * t[(2, 1)], s.z * t[(2, 2)],
        );
        let inv_diag = [1.0 / l[(0, 0)], 1.0 / l[(1, 1)], 1.0 / l[(2, 2)]];
        Shape {
            l,
            t,
            sin_rho,
            cos_rho,
            sin_phi,
            cos_phi,
            sin_lambda,
            cos_lambda,
            inv_diag,
        }
    }

    /// `L⁻¹·d` by forward substitution.
    #[inline]
    pub fn solve_lower(&self, d: [f64; 3]) -> [f64; 3] {
        let l = &self.l;
        let k = &self.inv_diag;
        let h0 = d[0] * k[0];
        let h1 = (d[1] - l[(1, 0)] * h0) * k[1];
        let h2 = (d[2] - l[(2, 0)] * h0 - l[(2, 1)] * h1) * k[2];
        [h0, h1, h2]
    }

    /// `L⁻ᵀ·u` by back substitution.
    #[inline]
    pub fn solve_upper_transposed(&self, u: [f64; 3]) -> [f64; 3] {
        let l = &self.l;
        let k = &self.inv_diag;
        let w2 = u[2] * k[2];
        let w1 = (u[1] - l[(2, 1)] * w2) * k[1];
        let w0 = (u[0] - l[(1, 0)] * w1 - l[(2, 0)] * w2) * k[0];
        [w0, w1, w2]
    }
}
