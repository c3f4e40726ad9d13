//! The fixed-size nalgebra types adsim uses everywhere, under short names.
//!
//! nalgebra stores a quaternion as `(i, j, k, w)` but `Quaternion::new(w, i, j, k)` is scalar
//! first; adsim's boundary order is `(w, x, y, z)`: convert with [`quat_to_wxyz`] and
//! [`quat_from_wxyz`], nowhere else.

pub use nalgebra::{
    Matrix3, Matrix4, Quaternion, SMatrix, SVector, UnitQuaternion, Vector3, Vector4,
};

/// `(w, x, y, z)` of a unit quaternion.
#[inline]
pub fn quat_to_wxyz(q: &UnitQuaternion<f64>) -> [f64; 4] {
    let q = q.quaternion();
    [q.w, q.i, q.j, q.k]
}

/// A unit quaternion from `(w, x, y, z)`, normalised (the input need not be exactly unit).
/// Returns `None` for a zero or non-finite quaternion.
#[inline]
pub fn quat_from_wxyz(wxyz: [f64; 4]) -> Option<UnitQuaternion<f64>> {
    let [w, x, y, z] = wxyz;
    let q = Quaternion::new(w, x, y, z);
    let n = q.norm();
    if !n.is_finite() || n == 0.0 {
        return None;
    }
    Some(UnitQuaternion::new_unchecked(q / n))
}
