//! The parameters of the joint refinement and their derivatives: the fitted [`State`] (focal
//! lengths, rotations and centres in the gauge camera 0 = world, |C1 - C0| = 1), the
//! [`Layout`] of the parameter vector (log focal steps, rotation increments, C1 on the unit
//! sphere, C2), a step's update, and the derivatives of the centred F's and projection
//! matrices with respect to every parameter that the pair and track terms are mapped by.

use super::track_term::{ProjectionDerivative, MAX_PARAMETERS};
use crate::geometry::{cross_matrix, rotation_exp};
use crate::views::Camera;
use nalgebra::{DVector, Matrix3, Matrix3x4, Vector2, Vector3};

/// Which focal lengths the refinement fits.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FocalFit {
    /// Three independent focal lengths.
    #[default]
    Free,
    /// One focal length for all three cameras (started at the geometric mean of the given ones).
    Shared,
    /// The given focal lengths are held.
    Held,
}

/// The state being fitted: focal lengths, rotations and centres (camera 0 = world).
#[derive(Debug, Clone, Copy)]
pub(super) struct State {
    pub(super) focal: [f64; 3],
    pub(super) rotation: [Matrix3<f64>; 3],
    pub(super) centre: [Vector3<f64>; 3],
}

impl State {
    /// `F_ij` of a pair in coordinates centred on the principal points:
    /// `D_j R_j [C_i - C_j]x R_i^T D_i` with `D = diag(1/f, 1/f, 1)` (since
    /// `[t_ij]x R_ij = R_j [C_i - C_j]x R_i^T`). The Sampson error does not change under the
    /// shift of origin, so it is the pixel Sampson error of the pixel F.
    pub(super) fn essential(&self, i: usize, j: usize) -> Matrix3<f64> {
        self.rotation[j] * cross_matrix(&(self.centre[i] - self.centre[j])) * self.rotation[i].transpose()
    }

    pub(super) fn fundamental(&self, i: usize, j: usize) -> Matrix3<f64> {
        scale_rows_cols(&self.essential(i, j), self.focal[j], self.focal[i])
    }

    /// `P_k = K_k [R_k | -R_k C_k]` in coordinates centred on the principal points.
    pub(super) fn projections(&self) -> [Matrix3x4<f64>; 3] {
        [0, 1, 2].map(|k| {
            let mut rt = Matrix3x4::zeros();
            rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&self.rotation[k]);
            rt.set_column(3, &(-(self.rotation[k] * self.centre[k])));
            Matrix3::from_diagonal(&Vector3::new(self.focal[k], self.focal[k], 1.0)) * rt
        })
    }

    pub(super) fn cameras(&self, principal_points: &[Vector2<f64>; 3]) -> [Camera; 3] {
        [0, 1, 2].map(|k| Camera {
            focal_length: self.focal[k],
            principal_point: principal_points[k],
            rotation: self.rotation[k],
            translation: -(self.rotation[k] * self.centre[k]),
        })
    }
}

/// `diag(1/fr, 1/fr, 1) M diag(1/fc, 1/fc, 1)`.
fn scale_rows_cols(m: &Matrix3<f64>, fr: f64, fc: f64) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[(r, c)] * if r < 2 { 1.0 / fr } else { 1.0 } * if c < 2 { 1.0 / fc } else { 1.0 })
}

/// An orthonormal basis of the plane orthogonal to the unit vector `u`.
fn tangent_basis(u: &Vector3<f64>) -> [Vector3<f64>; 2] {
    let helper = if u.x.abs() < 0.9 { Vector3::x() } else { Vector3::y() };
    let e1 = u.cross(&helper).normalize();
    [e1, u.cross(&e1)]
}

/// Layout of the parameter vector: focal steps, w1, w2, C1 tangent step, C2 step.
pub(super) struct Layout {
    n_focal: usize,
    focal: FocalFit,
}

impl Layout {
    pub(super) fn new(focal: FocalFit) -> Layout {
        Layout { n_focal: match focal { FocalFit::Free => 3, FocalFit::Shared => 1, FocalFit::Held => 0 }, focal }
    }

    pub(super) fn len(&self) -> usize {
        self.n_focal + 11
    }

    /// The focal step of camera k, if it has one.
    pub(super) fn focal_index(&self, k: usize) -> Option<usize> {
        match self.focal {
            FocalFit::Free => Some(k),
            FocalFit::Shared => Some(0),
            FocalFit::Held => None,
        }
    }

    pub(super) fn apply(&self, s: &State, delta: &DVector<f64>) -> State {
        let mut out = *s;
        for k in 0..3 {
            if let Some(i) = self.focal_index(k) {
                out.focal[k] = s.focal[k] * delta[i].exp();
            }
        }
        let o = self.n_focal;
        out.rotation[1] = rotation_exp(&Vector3::new(delta[o], delta[o + 1], delta[o + 2])) * s.rotation[1];
        out.rotation[2] = rotation_exp(&Vector3::new(delta[o + 3], delta[o + 4], delta[o + 5])) * s.rotation[2];
        let [e1, e2] = tangent_basis(&s.centre[1]);
        out.centre[1] = (s.centre[1] + e1 * delta[o + 6] + e2 * delta[o + 7]).normalize();
        out.centre[2] = s.centre[2] + Vector3::new(delta[o + 8], delta[o + 9], delta[o + 10]);
        out
    }

    /// Derivatives of the centred projection matrices `P_k = D_k [R_k | -R_k C_k]`,
    /// `D_k = diag(f_k, f_k, 1)`: `dP/ds_k = diag(f_k, f_k, 0) [R_k | -R_k C_k]`,
    /// `dP/dw = D [e_a]x [R | -R C]` and `dP/dC = D [0 | -R dC]`.
    pub(super) fn projection_derivatives(&self, s: &State) -> Vec<ProjectionDerivative> {
        let projections = s.projections();
        let mut out = Vec::with_capacity(MAX_PARAMETERS + 2);
        for (k, p) in projections.iter().enumerate() {
            if let Some(parameter) = self.focal_index(k) {
                let mut dp = *p;
                dp.row_mut(2).fill(0.0);
                out.push(ProjectionDerivative { parameter, view: k, dp });
            }
        }
        let o = self.n_focal;
        let unit = [Vector3::x(), Vector3::y(), Vector3::z()];
        let scaling = |k: usize| Matrix3::from_diagonal(&Vector3::new(s.focal[k], s.focal[k], 1.0));
        for (view, block) in [(1, o), (2, o + 3)] {
            let rt = Matrix3::from_diagonal(&Vector3::new(1.0 / s.focal[view], 1.0 / s.focal[view], 1.0)) * projections[view];
            for (a, ea) in unit.iter().enumerate() {
                out.push(ProjectionDerivative { parameter: block + a, view, dp: scaling(view) * cross_matrix(ea) * rt });
            }
        }
        let centre_step = |view: usize, dc: &Vector3<f64>| {
            let mut dp = Matrix3x4::zeros();
            dp.set_column(3, &(-(scaling(view) * (s.rotation[view] * dc))));
            dp
        };
        let [t1, t2] = tangent_basis(&s.centre[1]);
        out.push(ProjectionDerivative { parameter: o + 6, view: 1, dp: centre_step(1, &t1) });
        out.push(ProjectionDerivative { parameter: o + 7, view: 1, dp: centre_step(1, &t2) });
        for (a, ea) in unit.iter().enumerate() {
            out.push(ProjectionDerivative { parameter: o + 8 + a, view: 2, dp: centre_step(2, ea) });
        }
        out
    }

    /// Derivatives of the centred `F_ij` with respect to every parameter.
    pub(super) fn fundamental_derivatives(&self, s: &State, i: usize, j: usize) -> Vec<Matrix3<f64>> {
        let e = s.essential(i, j);
        let f = scale_rows_cols(&e, s.focal[j], s.focal[i]);
        let p = Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, 0.0));
        let mut d = vec![Matrix3::zeros(); self.len()];
        // dD/ds = -P D: the row scaling belongs to camera j, the column scaling to camera i.
        if let Some(k) = self.focal_index(j) {
            d[k] -= p * f;
        }
        if let Some(k) = self.focal_index(i) {
            d[k] -= f * p;
        }
        let o = self.n_focal;
        let unit = [Vector3::x(), Vector3::y(), Vector3::z()];
        for (a, ea) in unit.iter().enumerate() {
            let ex = cross_matrix(ea);
            // dR_k = [e_a]x R_k: dE/dw_j = [e_a]x E, dE/dw_i = -E [e_a]x.
            for (cam, block) in [(1, o), (2, o + 3)] {
                let mut de = Matrix3::zeros();
                if cam == j {
                    de += ex * e;
                }
                if cam == i {
                    de -= e * ex;
                }
                d[block + a] += scale_rows_cols(&de, s.focal[j], s.focal[i]);
            }
        }
        // dE/dC_i = R_j [dC]x R_i^T, dE/dC_j = -R_j [dC]x R_i^T.
        let centre_derivative = |dc: &Vector3<f64>, cam: usize| -> Matrix3<f64> {
            let base = s.rotation[j] * cross_matrix(dc) * s.rotation[i].transpose();
            let sign = if cam == i { 1.0 } else if cam == j { -1.0 } else { 0.0 };
            scale_rows_cols(&(base * sign), s.focal[j], s.focal[i])
        };
        let [t1, t2] = tangent_basis(&s.centre[1]);
        d[o + 6] += centre_derivative(&t1, 1);
        d[o + 7] += centre_derivative(&t2, 1);
        for (a, ea) in unit.iter().enumerate() {
            d[o + 8 + a] += centre_derivative(ea, 2);
        }
        d
    }
}

#[cfg(test)]
mod tests {
    use super::super::track_term::{self, Tracks};
    use super::*;
    use crate::views::PAIRS;

    fn state() -> State {
        State {
            focal: [900.0, 1100.0, 1300.0],
            rotation: [Matrix3::identity(), rotation_exp(&Vector3::new(0.1, -0.3, 0.05)), rotation_exp(&Vector3::new(-0.2, 0.4, 0.1))],
            centre: [Vector3::zeros(), Vector3::new(0.8, 0.1, 0.2).normalize(), Vector3::new(1.5, -0.4, 0.6)],
        }
    }

    #[test]
    fn the_derivatives_of_f_match_central_differences() {
        for focal in [FocalFit::Free, FocalFit::Shared, FocalFit::Held] {
            let layout = Layout::new(focal);
            let s = state();
            for (i, j) in PAIRS {
                let analytic = layout.fundamental_derivatives(&s, i, j);
                for p in 0..layout.len() {
                    let h = 1e-6;
                    let mut d = DVector::zeros(layout.len());
                    d[p] = h;
                    let plus = layout.apply(&s, &d).fundamental(i, j);
                    d[p] = -h;
                    let minus = layout.apply(&s, &d).fundamental(i, j);
                    let numeric = (plus - minus) / (2.0 * h);
                    let scale = s.fundamental(i, j).norm();
                    assert!((numeric - analytic[p]).norm() < 1e-8 * scale, "{focal:?} pair ({i},{j}) parameter {p}");
                }
            }
        }
    }

    /// The cost's residuals of one track.
    fn track_residuals(projections: &[Matrix3x4<f64>; 3], track: &[Vector2<f64>; 3]) -> Option<[f64; 6]> {
        track_term::residuals(projections, &Tracks::new(&[*track])).first().copied()
    }

    #[test]
    fn the_track_jacobian_matches_central_differences() {
        let s = state();
        // A point in front of the three cameras, observed with a few pixels of noise.
        let x = Vector3::new(0.6, -0.2, 4.0).push(1.0);
        let track = s.projections().map(|p| {
            let q = p * x;
            Vector2::new(q.x / q.z, q.y / q.z)
        });
        let track = [track[0] + Vector2::new(2.0, -1.0), track[1] + Vector2::new(-3.0, 1.5), track[2] + Vector2::new(0.5, 2.5)];
        for focal in [FocalFit::Free, FocalFit::Shared, FocalFit::Held] {
            let layout = Layout::new(focal);
            let (r, jac) = track_term::tests::jacobian_of(&s.projections(), &layout.projection_derivatives(&s), &track).unwrap();
            let reference = track_residuals(&s.projections(), &track).unwrap();
            assert!(r.iter().zip(&reference).all(|(a, b)| (a - b).abs() < 1e-9), "{r:?} against {reference:?}");
            assert!(r.iter().any(|v| v.abs() > 0.1), "the test needs residuals that are not zero");
            for p in 0..layout.len() {
                let h = 1e-6;
                let mut d = DVector::zeros(layout.len());
                d[p] = h;
                let plus = track_residuals(&layout.apply(&s, &d).projections(), &track).unwrap();
                d[p] = -h;
                let minus = track_residuals(&layout.apply(&s, &d).projections(), &track).unwrap();
                for k in 0..6 {
                    let numeric = (plus[k] - minus[k]) / (2.0 * h);
                    let tolerance = 1e-6 * (1.0 + numeric.abs());
                    assert!((numeric - jac[(k, p)]).abs() < tolerance, "{focal:?} residual {k} parameter {p}: {numeric} against {}", jac[(k, p)]);
                }
            }
            assert!(jac.columns(layout.len(), MAX_PARAMETERS - layout.len()).iter().all(|&v| v == 0.0));
        }
    }
}
