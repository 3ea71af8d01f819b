//! The vocabulary every stage shares: the three views' pairs, their matches and the cameras.
//! The ground floor of the crate: it imports nothing of it.

use nalgebra::{Matrix3, Matrix3x4, Vector2, Vector3};

/// The image pairs in the order used everywhere: (0,1), (0,2), (1,2).
pub const PAIRS: [(usize, usize); 3] = [(0, 1), (0, 2), (1, 2)];

/// Point matches of one pair (i, j) in pixels: `points_i[a]` in image i matches `points_j[a]`.
#[derive(Debug, Clone, Copy)]
pub struct PairMatches<'a> {
    pub points_i: &'a [[f64; 2]],
    pub points_j: &'a [[f64; 2]],
}

/// Pixel matches of one pair, owned: (points in image i, points in image j).
pub type PairPixels = (Vec<[f64; 2]>, Vec<[f64; 2]>);

/// One pinhole camera (square pixels, no skew) with its pose `X_cam = R X_world + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Camera {
    pub focal_length: f64,
    pub principal_point: Vector2<f64>,
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
}

impl Camera {
    pub fn calibration(&self) -> Matrix3<f64> {
        let (f, c) = (self.focal_length, self.principal_point);
        Matrix3::new(f, 0.0, c.x, 0.0, f, c.y, 0.0, 0.0, 1.0)
    }

    /// Centre in world coordinates, `-R^T t`.
    pub fn centre(&self) -> Vector3<f64> {
        -(self.rotation.transpose() * self.translation)
    }

    /// `P = K [R | t]`, pixels from homogeneous world points.
    pub fn projection(&self) -> Matrix3x4<f64> {
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation);
        rt.set_column(3, &self.translation);
        self.calibration() * rt
    }
}
