//! PHANToM forward kinematics, Jacobian and cylindrical coordinates (spec §2).

use nalgebra::{Matrix3, Vector3};

use crate::params::ArmGeometry;

/// Handle position `x(q)` in the Phantom frame, m (eq 22).
///
/// ```
/// use control_core::{kinematics, params::ArmGeometry};
/// use nalgebra::Vector3;
///
/// let geom = ArmGeometry::default();
/// // At q = 0 the handle is `a` ahead of the base and `b` below it.
/// let x = kinematics::forward(&geom, &Vector3::zeros());
/// assert!((x - Vector3::new(0.0, geom.a, -geom.b)).norm() < 1e-12);
/// ```
pub fn forward(geom: &ArmGeometry, q: &Vector3<f64>) -> Vector3<f64> {
    let (s1, c1) = q.x.sin_cos();
    let (s2, c2) = q.y.sin_cos();
    let (s3, c3) = q.z.sin_cos();
    let r = geom.a * c2 + geom.b * s3;
    Vector3::new(-s1 * r, c1 * r, geom.a * s2 - geom.b * c3)
}

/// Jacobian `J(q) = ∂x/∂q` (eq 24).
pub fn jacobian(geom: &ArmGeometry, q: &Vector3<f64>) -> Matrix3<f64> {
    let (s1, c1) = q.x.sin_cos();
    let (s2, c2) = q.y.sin_cos();
    let (s3, c3) = q.z.sin_cos();
    let (a, b) = (geom.a, geom.b);
    let r = a * c2 + b * s3;
    Matrix3::new(
        -c1 * r,
        a * s1 * s2,
        -b * s1 * c3,
        -s1 * r,
        -a * c1 * s2,
        b * c1 * c3,
        0.0,
        a * c2,
        b * s3,
    )
}

/// Cylindrical coordinates of the handle (spec §2).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Cylindrical {
    /// Azimuth θ = θ1, rad.
    pub theta: f64,
    /// Distance from the base axis, m.
    pub r: f64,
    /// Height, m.
    pub z: f64,
}

/// The handle's cylindrical coordinates at `q`.
pub fn cylindrical(geom: &ArmGeometry, q: &Vector3<f64>) -> Cylindrical {
    Cylindrical {
        theta: q.x,
        r: geom.a * q.y.cos() + geom.b * q.z.sin(),
        z: geom.a * q.y.sin() - geom.b * q.z.cos(),
    }
}
