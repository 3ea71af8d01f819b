//! Triangulation of corrected points (paper Sec. 9, Eqs. 25-28).
//!
//! Eq. (27) stacks, for every view of a point, the two rows `x P_3 - P_1`, `y P_3 - P_2` of
//! its projection matrix; here `P = K [R | t]` in pixels and `(x, y)` are the corrected pixel
//! coordinates. (In the paper's printed form the `x`, `y` multiplying `P_3` are pixel
//! coordinates measured from the principal point while `P` is the f0-normalised matrix of
//! Eq. (25), hence the `f0 P_1`: mixing the normalised vectors of Sec. 8 into Eq. (27) would be
//! wrong.) The rows are normalised and solved by least squares over all available views;
//! after optimal correction the rays meet exactly, so any subset gives the same point.
//!
//! Eq. (28) flips the sign of all points when most lie behind camera 0. As printed it flips
//! only the points, which leaves them inconsistent with the cameras: a mirror image through
//! camera 0's centre must also negate the camera centres (`C_k -> -C_k`, rotations unchanged;
//! then `R_k (-X - (-C_k)) = -R_k (X - C_k)` projects to the same pixel). [`mirror_cameras`]
//! does that.

use crate::views::Camera;
use nalgebra::{Matrix3, Matrix3x4, Vector3};

/// Least-squares point from the views where `points[k]` is `Some`, or `None` when the
/// normal equations are singular (rays parallel or fewer than two views).
pub fn triangulate(projections: &[Matrix3x4<f64>; 3], points: &[Option<[f64; 2]>; 3]) -> Option<Vector3<f64>> {
    // Upper triangle of A^T A and A^T b for the unit-normalised rows of Eq. (27).
    let (mut s00, mut s01, mut s02, mut s11, mut s12, mut s22) = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let (mut r0, mut r1, mut r2) = (0.0, 0.0, 0.0);
    let mut views = 0;
    for (p, x) in projections.iter().zip(points) {
        let Some([u, v]) = *x else { continue };
        views += 1;
        for (coord, row) in [(u, 0), (v, 1)] {
            let a = [
                coord * p[(2, 0)] - p[(row, 0)],
                coord * p[(2, 1)] - p[(row, 1)],
                coord * p[(2, 2)] - p[(row, 2)],
                coord * p[(2, 3)] - p[(row, 3)],
            ];
            let n2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
            if !(n2 > 0.0) {
                continue;
            }
            let w = 1.0 / n2;
            s00 += w * a[0] * a[0];
            s01 += w * a[0] * a[1];
            s02 += w * a[0] * a[2];
            s11 += w * a[1] * a[1];
            s12 += w * a[1] * a[2];
            s22 += w * a[2] * a[2];
            r0 -= w * a[0] * a[3];
            r1 -= w * a[1] * a[3];
            r2 -= w * a[2] * a[3];
        }
    }
    if views < 2 {
        return None;
    }
    let ata = Matrix3::new(s00, s01, s02, s01, s11, s12, s02, s12, s22);
    let x = ata.cholesky()?.solve(&Vector3::new(r0, r1, r2));
    x.iter().all(|v| v.is_finite()).then_some(x)
}

/// Depth of a world point in a camera (`z` of `R X + t`).
pub fn depth(camera: &Camera, x: &Vector3<f64>) -> f64 {
    (camera.rotation * x + camera.translation).z
}

/// Pixel projection of a world point.
pub fn project(camera: &Camera, x: &Vector3<f64>) -> [f64; 2] {
    let p = camera.calibration() * (camera.rotation * x + camera.translation);
    [p.x / p.z, p.y / p.z]
}

/// Eq. (28): true when the points seen by camera 0 lie mostly behind it.
pub fn is_mirrored(camera0: &Camera, points: &[Vector3<f64>]) -> bool {
    let s: i64 = points
        .iter()
        .map(|x| {
            let z = depth(camera0, x);
            (z > 0.0) as i64 - (z < 0.0) as i64
        })
        .sum();
    s < 0
}

/// The mirror image through the world origin (camera 0's centre): centres negated, rotations
/// kept, so that the cameras stay consistent with the negated points.
pub fn mirror_cameras(cameras: &[Camera; 3]) -> [Camera; 3] {
    cameras.map(|c| {
        let centre = -c.centre();
        Camera { translation: -(c.rotation * centre), ..c }
    })
}
