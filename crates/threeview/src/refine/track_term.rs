//! The three-view tracks' term of the joint refinement ([`crate::refine`]): each track's point
//! is triangulated linearly from its three observations (Eq. 27) and its six reprojection
//! errors count under the Cauchy loss. The point is a function of the cameras, so its
//! Jacobian goes through the triangulation's normal equations ([`block_jacobian`]).
//!
//! Tracks are evaluated [`LANES`] at a time, as structure of arrays: every quantity of the
//! one-track computation becomes a [`Lanes`] of plain `[f64; LANES]` arithmetic
//! ([`super::lanes`]), which LLVM turns into vector instructions (compiled for AVX-512 and AVX2
//! and chosen at run time; the baseline's SSE2 otherwise).
//!
//! Each lane performs exactly the IEEE operations, in the same order, that the one-track code
//! on nalgebra performs: products summed as `gemv` orders them (column after column), dots as
//! nalgebra's `dot` (`(a0 b0 + a1 b1) + a2 b2` for three entries, `(a0 b0 + a2 b2) +
//! (a1 b1 + a3 b3)` for four), its 3 x 3 `try_inverse` (cofactors) and `cholesky` / `solve`, and
//! the `+=` onto zero of its sums (`0 + x` turns -0 into +0). Rust does not contract a product
//! and a sum into an FMA, vector or not. Tracks the one-track code rejects are rejected here
//! too, and the 14 x 14 sums add the tracks one after another in their order (vectorised over
//! the matrix entries, never across tracks). So every result is bit for bit that of the
//! track-by-track loop, which the tests keep as their reference. Why it matters: a change that
//! only altered rounding in these sums once flipped a weakly determined triplet's verdict.

use super::lanes::{dot3, dot4_h, equation_row, project, row3, select, Lanes, LANES};
use crate::simd::wide_variants;
use nalgebra::{Matrix3x4, SMatrix, SVector, Vector2};

/// Most parameters a layout has (three focal lengths, two rotations, C1 on the sphere, C2).
pub(crate) const MAX_PARAMETERS: usize = 14;

/// `MAX_PARAMETERS` rounded up to whole [`Lanes`], for the sums over the matrix entries.
const PADDED: usize = MAX_PARAMETERS.div_ceil(LANES) * LANES;

/// The derivative of one view's centred projection matrix with respect to one parameter (each
/// parameter moves a single view, except the shared focal length, which has one entry per view).
pub(crate) struct ProjectionDerivative {
    pub parameter: usize,
    pub view: usize,
    pub dp: Matrix3x4<f64>,
}

/// Centred observations of the tracks, [`LANES`] to a block: `obs[v][c][l]` is coordinate `c`
/// in view `v` of the block's track `l`. Lanes past `count` repeat the block's first track.
struct Block {
    obs: [[Lanes; 2]; 3],
    count: usize,
}

impl Block {
    /// Which lanes hold one of the block's tracks.
    #[inline(always)]
    fn present(&self) -> [bool; LANES] {
        let mut present = [false; LANES];
        present[..self.count].fill(true);
        present
    }
}

/// The tracks of a refinement, in blocks.
pub(crate) struct Tracks {
    blocks: Vec<Block>,
}

impl Tracks {
    /// `tracks`: centred pixels in views 0, 1, 2.
    pub(crate) fn new(tracks: &[[Vector2<f64>; 3]]) -> Tracks {
        let blocks = tracks
            .chunks(LANES)
            .map(|chunk| {
                let lane = |l: usize| &chunk[if l < chunk.len() { l } else { 0 }];
                let obs = [0, 1, 2].map(|v| [0, 1].map(|c| Lanes(std::array::from_fn(|l| lane(l)[v][c]))));
                Block { obs, count: chunk.len() }
            })
            .collect();
        Tracks { blocks }
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.blocks.is_empty()
    }
}

/// Reprojection errors (pixels, u and v per view) of a block's tracks, each point triangulated
/// linearly from its three observations as `triangulation::triangulate` does it (a degenerate
/// row of Eq. 27 left out of the sums, the normal equations solved by nalgebra's Cholesky), and
/// which tracks count: in the block, normal equations positive definite, point finite and off
/// every camera's principal plane.
#[inline(always)]
fn block_residuals(projections: &[Matrix3x4<f64>; 3], block: &Block) -> ([Lanes; 6], [bool; LANES]) {
    let mut valid = block.present();
    let zero = Lanes::splat(0.0);
    // Upper triangle of A^T A and A^T b.
    let [mut s00, mut s01, mut s02, mut s11, mut s12, mut s22] = [zero; 6];
    let [mut r0, mut r1, mut r2] = [zero; 3];
    for (v, p) in projections.iter().enumerate() {
        for c in 0..2 {
            let a = equation_row(p, c, block.obs[v][c]);
            let n2 = a[0] * a[0] + a[1] * a[1] + a[2] * a[2];
            let used = n2.0.map(|n| n > 0.0);
            let w = 1.0 / n2;
            s00 = select(&used, s00 + w * a[0] * a[0], s00);
            s01 = select(&used, s01 + w * a[0] * a[1], s01);
            s02 = select(&used, s02 + w * a[0] * a[2], s02);
            s11 = select(&used, s11 + w * a[1] * a[1], s11);
            s12 = select(&used, s12 + w * a[1] * a[2], s12);
            s22 = select(&used, s22 + w * a[2] * a[2], s22);
            r0 = select(&used, r0 - w * a[0] * a[3], r0);
            r1 = select(&used, r1 - w * a[1] * a[3], r1);
            r2 = select(&used, r2 - w * a[2] * a[3], r2);
        }
    }
    // nalgebra's Cholesky, column by column: each column first takes `-L_jk L_rk` of the
    // previous ones (an axpy), then its diagonal's square root, which fails when it is zero or
    // not `>= 0` (so also for -0 and NaN).
    let mut positive = |d: &Lanes| {
        for (ok, d) in valid.iter_mut().zip(d.0) {
            *ok &= d > 0.0;
        }
    };
    positive(&s00);
    let l00 = s00.map(f64::sqrt);
    let (l10, l20) = (s01 / l00, s02 / l00);
    let d1 = -l10 * l10 + s11;
    let m21 = -l10 * l20 + s12;
    positive(&d1);
    let l11 = d1.map(f64::sqrt);
    let l21 = m21 / l11;
    let d2 = -l21 * l21 + (-l20 * l20 + s22);
    positive(&d2);
    let l22 = d2.map(f64::sqrt);
    // Forward substitution (axpys of the solved entries), then back substitution with the
    // transposed factor (dots over the entries below, onto zero).
    let y0 = r0 / l00;
    let (b1, b2) = (-y0 * l10 + r1, -y0 * l20 + r2);
    let y1 = b1 / l11;
    let y2 = (-y1 * l21 + b2) / l22;
    let x2 = (y2 - zero) / l22;
    let x1 = (y1 - (zero + l21 * x2)) / l11;
    let x0 = (y0 - (zero + l10 * x1 + l20 * x2)) / l00;
    let x = [x0, x1, x2];
    let mut residuals = [zero; 6];
    for (v, p) in projections.iter().enumerate() {
        let q = project(p, &x);
        for (l, ok) in valid.iter_mut().enumerate() {
            *ok &= q[2].0[l].abs() > 0.0 && x.iter().all(|x| x.0[l].is_finite());
        }
        residuals[2 * v] = q[0] / q[2] - block.obs[v][0];
        residuals[2 * v + 1] = q[1] / q[2] - block.obs[v][1];
    }
    (residuals, valid)
}

/// Reprojection errors (pixels, u and v per view) and their Jacobian for a block of tracks.
struct BlockJacobian {
    residuals: [Lanes; 6],
    jacobian: [[Lanes; MAX_PARAMETERS]; 6],
    /// The tracks that count: in the block, rows of Eq. (27) not degenerate, normal equations
    /// invertible, the point finite and off every camera's principal plane.
    valid: [bool; LANES],
}

/// Reprojection errors of a block's tracks triangulated linearly from their observations
/// (Eq. 27), and their derivatives with respect to the parameters. The point solves the normal
/// equations of the triangulation: with the rows `a = (a', a4)` of Eq. (27), weights
/// `w = 1/|a'|^2`, `e = a'.X + a4` and `S = sum w a' a'^T`, `sum w e a' = 0`, so
/// `dX = -S^-1 sum (dw e a' + w e da' + w (da.[X; 1]) a')`.
///
/// Unlike `triangulate` (the cost's), a degenerate row rejects the track rather than dropping
/// out of the sums, and `S` is inverted by cofactors: the same point to rounding, but each has
/// its own rounding, kept as it was.
#[inline(always)]
fn block_jacobian(projections: &[Matrix3x4<f64>; 3], derivatives: &[ProjectionDerivative], block: &Block) -> BlockJacobian {
    let mut valid = block.present();
    let zero = Lanes::splat(0.0);
    let mut rows = [[zero; 4]; 6];
    let mut weights = [zero; 6];
    // S (symmetric: a_i a_j and a_j a_i round alike) and the right-hand side -sum w a4 a'.
    let mut s = [[zero; 3]; 3];
    let mut rhs = [zero; 3];
    for (v, p) in projections.iter().enumerate() {
        for c in 0..2 {
            let a = equation_row(p, c, block.obs[v][c]);
            let a3 = [a[0], a[1], a[2]];
            // `norm_squared` adds the column's dot onto zero.
            let n2 = zero + dot3(&a3, &a3);
            for (ok, n) in valid.iter_mut().zip(n2.0) {
                *ok &= n > 0.0;
            }
            rows[2 * v + c] = a;
            weights[2 * v + c] = 1.0 / n2;
            for i in 0..3 {
                for j in i..3 {
                    s[i][j] = s[i][j] + a3[i] * a3[j] / n2;
                }
                rhs[i] = rhs[i] - a3[i] * (a[3] / n2);
            }
        }
    }
    let [m11, m12, m13] = s[0];
    let [m21, m22, m23] = [m12, s[1][1], s[1][2]];
    let [m31, m32, m33] = [m13, m23, s[2][2]];
    // nalgebra's `try_inverse` of a 3 x 3: cofactors over the determinant, `None` when it is zero.
    let minor_m12_m23 = m22 * m33 - m32 * m23;
    let minor_m11_m23 = m21 * m33 - m31 * m23;
    let minor_m11_m22 = m21 * m32 - m31 * m22;
    let det = m11 * minor_m12_m23 - m12 * minor_m11_m23 + m13 * minor_m11_m22;
    for (ok, d) in valid.iter_mut().zip(det.0) {
        *ok &= d != 0.0;
    }
    let inv = [
        [minor_m12_m23 / det, (m13 * m32 - m33 * m12) / det, (m12 * m23 - m22 * m13) / det],
        [-minor_m11_m23 / det, (m11 * m33 - m31 * m13) / det, (m13 * m21 - m23 * m11) / det],
        [minor_m11_m22 / det, (m12 * m31 - m32 * m11) / det, (m11 * m22 - m21 * m12) / det],
    ];
    let mut x = rhs;
    for (i, x) in x.iter_mut().enumerate() {
        *x = row3(inv[i], &rhs);
    }
    let q = [project(&projections[0], &x), project(&projections[1], &x), project(&projections[2], &x)];
    for (l, ok) in valid.iter_mut().enumerate() {
        *ok &= q.iter().all(|q| q[2].0[l].abs() > 0.0) && x.iter().all(|x| x.0[l].is_finite());
    }
    let mut residuals = [zero; 6];
    for v in 0..3 {
        residuals[2 * v] = q[v][0] / q[v][2] - block.obs[v][0];
        residuals[2 * v + 1] = q[v][1] / q[v][2] - block.obs[v][1];
    }
    // e = a.[X; 1] of every row: the same for every derivative.
    let mut e = [zero; 6];
    for (e, a) in e.iter_mut().zip(&rows) {
        *e = dot4_h(a, &x);
    }
    let mut jacobian = [[zero; MAX_PARAMETERS]; 6];
    for d in derivatives {
        let v = d.view;
        let mut g = [zero; 3];
        for c in 0..2 {
            let (a, w, e) = (&rows[2 * v + c], weights[2 * v + c], e[2 * v + c]);
            let da = equation_row(&d.dp, c, block.obs[v][c]);
            let dw = -2.0 * w * w * dot3(&[a[0], a[1], a[2]], &[da[0], da[1], da[2]]);
            let along_a = dw * e + w * dot4_h(&da, &x);
            let along_da = w * e;
            for i in 0..3 {
                g[i] = g[i] + (a[i] * along_a + da[i] * along_da);
            }
        }
        let mut dx = g;
        for (i, dx) in dx.iter_mut().enumerate() {
            *dx = -row3(inv[i], &g);
        }
        // The derivative's own view moves by dP [X; 1] besides the point's dX.
        let moved = project(&d.dp, &x);
        for u in 0..3 {
            let p = &projections[u];
            let mut dq = dx;
            for (i, dq) in dq.iter_mut().enumerate() {
                *dq = row3([p[(i, 0)], p[(i, 1)], p[(i, 2)]], &dx);
                if u == v {
                    *dq = *dq + moved[i];
                }
            }
            let [qx, qy, qz] = q[u];
            let column = d.parameter;
            jacobian[2 * u][column] = jacobian[2 * u][column] + (dq[0] * qz - qx * dq[2]) / (qz * qz);
            jacobian[2 * u + 1][column] = jacobian[2 * u + 1][column] + (dq[1] * qz - qy * dq[2]) / (qz * qz);
        }
    }
    BlockJacobian { residuals, jacobian, valid }
}

type NormalEquations = (SMatrix<f64, MAX_PARAMETERS, MAX_PARAMETERS>, SVector<f64, MAX_PARAMETERS>);

wide_variants! {
    /// The reprojection errors of the tracks that count, in their order (what the cost sums).
    pub(crate) fn residuals / residuals_at(projections: &[Matrix3x4<f64>; 3], tracks: &Tracks) -> Vec<[f64; 6]> = residuals_lanes;
}

wide_variants! {
    /// `J^T W J` and `J^T W r` of the tracks' residuals, with the Cauchy weights
    /// `1 / (1 + r^2/s^2)` of the iteratively reweighted problem (`None`: unweighted). Rows and
    /// columns past the layout's parameters are zero.
    pub(crate) fn normal_equations / normal_equations_at(
        projections: &[Matrix3x4<f64>; 3],
        derivatives: &[ProjectionDerivative],
        tracks: &Tracks,
        scale: Option<f64>,
    ) -> NormalEquations = normal_equations_lanes;
}

/// [`residuals`] for the instruction set of the caller (inlined into each variant).
#[inline(always)]
fn residuals_lanes(projections: &[Matrix3x4<f64>; 3], tracks: &Tracks) -> Vec<[f64; 6]> {
    let mut out = Vec::with_capacity(tracks.blocks.len() * LANES);
    for block in &tracks.blocks {
        let (r, valid) = block_residuals(projections, block);
        for l in (0..LANES).filter(|&l| valid[l]) {
            out.push([r[0].0[l], r[1].0[l], r[2].0[l], r[3].0[l], r[4].0[l], r[5].0[l]]);
        }
    }
    out
}

/// [`normal_equations`] for the instruction set of the caller (inlined into each variant).
#[inline(always)]
fn normal_equations_lanes(
    projections: &[Matrix3x4<f64>; 3],
    derivatives: &[ProjectionDerivative],
    tracks: &Tracks,
    scale: Option<f64>,
) -> NormalEquations {
    const HALVES: usize = PADDED / LANES;
    // h[i][j / LANES].0[j % LANES] is entry (i, j) of J^T W J; g likewise.
    let zero = Lanes::splat(0.0);
    let mut h = [[zero; HALVES]; MAX_PARAMETERS];
    let mut g = [zero; HALVES];
    // Rows past the last parameter any derivative moves are zero (a layout of fewer parameters).
    let rows = derivatives.iter().map(|d| d.parameter + 1).max().unwrap_or(0);
    for block in &tracks.blocks {
        let bj = block_jacobian(projections, derivatives, block);
        for l in (0..LANES).filter(|&l| bj.valid[l]) {
            let r: [f64; 6] = bj.residuals.map(|r| r.0[l]);
            let w = r.map(|r| scale.map_or(1.0, |s| 1.0 / (1.0 + r * r / (s * s))));
            // This track's rows of W J, padded with zeros to whole lanes.
            let mut weighted = [[zero; HALVES]; 6];
            for (row, (jk, wk)) in weighted.iter_mut().zip(bj.jacobian.iter().zip(w)) {
                for (p, j) in jk.iter().enumerate() {
                    row[p / LANES].0[p % LANES] = wk * j.0[l];
                }
            }
            // `gemm_tr`: entry (i, j) += the dot of columns i of J and j of W J, a dot of six
            // entries (nalgebra's loop: onto zero, one after another), then added to the sum.
            for (i, hi) in h.iter_mut().enumerate().take(rows) {
                for (half, hij) in hi.iter_mut().enumerate() {
                    let mut dot = zero;
                    for (jk, wk) in bj.jacobian.iter().zip(&weighted) {
                        dot = dot + jk[i].0[l] * wk[half];
                    }
                    *hij = dot + *hij;
                }
            }
            for (half, gj) in g.iter_mut().enumerate() {
                let mut dot = zero;
                for k in 0..6 {
                    dot = dot + weighted[k][half] * r[k];
                }
                *gj = dot + *gj;
            }
        }
    }
    (SMatrix::from_fn(|i, j| h[i][j / LANES].0[j % LANES]), SVector::from_fn(|j, _| g[j / LANES].0[j % LANES]))
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::geometry::rotation_exp;
    use crate::simd::Width;
    use crate::triangulation::triangulate;
    use nalgebra::{Matrix3, Vector3, Vector4};
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// One track's residuals and Jacobian from the block code (for the finite-difference test
    /// in `refine/mod.rs`).
    pub(crate) fn jacobian_of(
        projections: &[Matrix3x4<f64>; 3],
        derivatives: &[ProjectionDerivative],
        track: &[Vector2<f64>; 3],
    ) -> Option<([f64; 6], SMatrix<f64, 6, MAX_PARAMETERS>)> {
        let tracks = Tracks::new(&[*track]);
        let bj = block_jacobian(projections, derivatives, &tracks.blocks[0]);
        bj.valid[0].then(|| (bj.residuals.map(|r| r.0[0]), SMatrix::from_fn(|k, p| bj.jacobian[k][p].0[0])))
    }

    /// The reference: one track at a time on nalgebra, as the refinement computed it before
    /// the tracks were batched.
    fn reference_residuals(projections: &[Matrix3x4<f64>; 3], track: &[Vector2<f64>; 3]) -> Option<[f64; 6]> {
        let x = triangulate(projections, &track.map(|x| Some([x.x, x.y])))?;
        let mut r = [0.0; 6];
        for (v, p) in projections.iter().enumerate() {
            let q = p * x.push(1.0);
            if !(q.z.abs() > 0.0) {
                return None;
            }
            r[2 * v] = q.x / q.z - track[v].x;
            r[2 * v + 1] = q.y / q.z - track[v].y;
        }
        Some(r)
    }

    fn reference_jacobian(
        projections: &[Matrix3x4<f64>; 3],
        derivatives: &[ProjectionDerivative],
        track: &[Vector2<f64>; 3],
    ) -> Option<([f64; 6], SMatrix<f64, 6, MAX_PARAMETERS>)> {
        let mut rows = [Vector4::zeros(); 6];
        let mut weights = [0.0; 6];
        let mut s = Matrix3::zeros();
        let mut rhs = Vector3::zeros();
        for (v, p) in projections.iter().enumerate() {
            for (c, coord) in [track[v].x, track[v].y].into_iter().enumerate() {
                let a: Vector4<f64> = (p.row(2) * coord - p.row(c)).transpose();
                let a3 = a.xyz();
                let n2 = a3.norm_squared();
                if !(n2 > 0.0) {
                    return None;
                }
                rows[2 * v + c] = a;
                weights[2 * v + c] = 1.0 / n2;
                s += a3 * a3.transpose() / n2;
                rhs -= a3 * (a.w / n2);
            }
        }
        let s_inv = s.try_inverse()?;
        let x = s_inv * rhs;
        let xh = x.push(1.0);
        let q: [Vector3<f64>; 3] = [0, 1, 2].map(|v| projections[v] * xh);
        if q.iter().any(|q| !(q.z.abs() > 0.0)) || !x.iter().all(|v| v.is_finite()) {
            return None;
        }
        let mut r = [0.0; 6];
        for v in 0..3 {
            r[2 * v] = q[v].x / q[v].z - track[v].x;
            r[2 * v + 1] = q[v].y / q[v].z - track[v].y;
        }
        let mut jac = SMatrix::<f64, 6, MAX_PARAMETERS>::zeros();
        for d in derivatives {
            let v = d.view;
            let mut g = Vector3::zeros();
            for (c, coord) in [track[v].x, track[v].y].into_iter().enumerate() {
                let (a, w) = (rows[2 * v + c], weights[2 * v + c]);
                let da: Vector4<f64> = (d.dp.row(2) * coord - d.dp.row(c)).transpose();
                let e = a.dot(&xh);
                let dw = -2.0 * w * w * a.xyz().dot(&da.xyz());
                g += a.xyz() * (dw * e + w * da.dot(&xh)) + da.xyz() * (w * e);
            }
            let dx = -(s_inv * g);
            for u in 0..3 {
                let mut dq = projections[u].fixed_view::<3, 3>(0, 0) * dx;
                if u == v {
                    dq += d.dp * xh;
                }
                jac[(2 * u, d.parameter)] += (dq.x * q[u].z - q[u].x * dq.z) / (q[u].z * q[u].z);
                jac[(2 * u + 1, d.parameter)] += (dq.y * q[u].z - q[u].y * dq.z) / (q[u].z * q[u].z);
            }
        }
        Some((r, jac))
    }

    fn reference_normal_equations(
        projections: &[Matrix3x4<f64>; 3],
        derivatives: &[ProjectionDerivative],
        tracks: &[[Vector2<f64>; 3]],
        scale: Option<f64>,
    ) -> NormalEquations {
        let mut h = SMatrix::<f64, MAX_PARAMETERS, MAX_PARAMETERS>::zeros();
        let mut g = SVector::<f64, MAX_PARAMETERS>::zeros();
        for t in tracks {
            let Some((r, jac)) = reference_jacobian(projections, derivatives, t) else { continue };
            let w = SVector::<f64, 6>::from_fn(|k, _| scale.map_or(1.0, |s| 1.0 / (1.0 + r[k] * r[k] / (s * s))));
            let weighted = SMatrix::<f64, 6, MAX_PARAMETERS>::from_fn(|k, p| w[k] * jac[(k, p)]);
            h.gemm_tr(1.0, &jac, &weighted, 1.0);
            g.gemm_tr(1.0, &weighted, &SVector::<f64, 6>::from_column_slice(&r), 1.0);
        }
        (h, g)
    }

    /// `P = diag(f, f, 1) [R | -R C]`.
    fn camera(f: f64, w: Vector3<f64>, centre: Vector3<f64>) -> Matrix3x4<f64> {
        let r = rotation_exp(&w);
        let mut rt = Matrix3x4::zeros();
        rt.fixed_view_mut::<3, 3>(0, 0).copy_from(&r);
        rt.set_column(3, &(-(r * centre)));
        Matrix3::from_diagonal(&Vector3::new(f, f, 1.0)) * rt
    }

    /// Derivatives in any order, views and parameters (below `parameters`) random, some
    /// parameters repeated (as the shared focal length is), entries of very different sizes.
    fn derivatives(rng: &mut StdRng, count: usize, parameters: usize) -> Vec<ProjectionDerivative> {
        (0..count)
            .map(|_| ProjectionDerivative {
                parameter: rng.random_range(0..parameters),
                view: rng.random_range(0..3),
                dp: Matrix3x4::from_fn(|_, _| rng.random_range(-1.0..1.0) * 10f64.powi(rng.random_range(-3..4))),
            })
            .collect()
    }

    /// Tracks of points in front of and behind the cameras, with noise, and degenerate ones:
    /// points at infinity (parallel rays), a coordinate that zeroes a row of Eq. (27) in view 2
    /// (`zero_row`), observations so large that the sums overflow, NaN.
    fn tracks(rng: &mut StdRng, projections: &[Matrix3x4<f64>; 3], n: usize, zero_row: Option<f64>) -> Vec<[Vector2<f64>; 3]> {
        (0..n)
            .map(|_| {
                let kind = rng.random_range(0..10);
                let depth = if kind == 0 { -rng.random_range(1.0..5.0) } else { rng.random_range(1.0..8.0) };
                let x = Vector4::new(rng.random_range(-1.0..1.0) * depth, rng.random_range(-1.0..1.0) * depth, depth, if kind == 1 { 0.0 } else { 1.0 });
                let mut t = projections.map(|p| {
                    let q = p * x;
                    Vector2::new(q.x / q.z + rng.random_range(-2.0..2.0), q.y / q.z + rng.random_range(-2.0..2.0))
                });
                match kind {
                    2 => t[rng.random_range(0..3)].x = f64::NAN,
                    3 => t[rng.random_range(0..3)].y = 1e300,
                    4 => {
                        if let Some(z) = zero_row {
                            t[2].x = z;
                        }
                    }
                    _ => {}
                }
                t
            })
            .collect()
    }

    fn bits<const R: usize, const C: usize>(m: &SMatrix<f64, R, C>) -> Vec<u64> {
        m.iter().map(|v| v.to_bits()).collect()
    }

    /// The batched sums, every instruction-set variant this CPU runs, against the one-track
    /// reference, compared bit for bit, over block sizes that leave partial blocks.
    #[test]
    fn the_batched_track_term_is_bit_identical_to_one_track_at_a_time() {
        let mut rng = StdRng::seed_from_u64(15);
        let regular = [
            camera(900.0, Vector3::zeros(), Vector3::zeros()),
            camera(1100.0, Vector3::new(0.1, -0.3, 0.05), Vector3::new(0.8, 0.1, 0.2)),
            camera(1300.0, Vector3::new(-0.2, 0.4, 0.1), Vector3::new(1.5, -0.4, 0.6)),
        ];
        // View 2's first row twice its third: an observed x of 2 zeroes its row of Eq. (27).
        let mut crafted = regular;
        let third = crafted[2].row(2).into_owned();
        crafted[2].set_row(0, &(third * 2.0));
        // Third columns zero: every S is singular (determinant exactly zero).
        let mut singular = regular;
        for p in &mut singular {
            p.set_column(2, &Vector3::zeros());
        }
        // View 0's third row zero: every point is on its principal plane (depth zero).
        let mut flat = regular;
        flat[0].set_row(2, &nalgebra::RowVector4::zeros());
        let mut counted = [0usize; 2];
        // (cameras, cameras that observed the tracks, the coordinate zeroing a row in view 2)
        let cases = [(regular, regular, None), (crafted, crafted, Some(2.0)), (singular, regular, None), (flat, regular, None)];
        for (projections, observed, zero_row) in cases {
            for n in [0, 1, 7, 8, 9, 30, 133] {
                let tracks = tracks(&mut rng, &observed, n, zero_row);
                let count = rng.random_range(11..16);
                let parameters = [11, 12, MAX_PARAMETERS][rng.random_range(0..3)];
                let derivatives = derivatives(&mut rng, count, parameters);
                let batched = Tracks::new(&tracks);
                let reference: Vec<[f64; 6]> = tracks.iter().filter_map(|t| reference_residuals(&projections, t)).collect();
                // The dispatched function and every instruction set this CPU runs.
                let mut variants: Vec<(String, Vec<[f64; 6]>)> = vec![("dispatched".into(), residuals(&projections, &batched))];
                for w in Width::all().into_iter().filter(|w| w.runs_here()) {
                    variants.push((format!("{w:?}"), residuals_at(w, &projections, &batched)));
                }
                let as_bits = |r: &[[f64; 6]]| r.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
                for (name, r) in &variants {
                    assert_eq!(as_bits(r), as_bits(&reference), "residuals, {name}, {n} tracks");
                }
                counted[0] += reference.len();
                for scale in [Some(1.0), Some(3.5), None] {
                    let (h0, g0) = reference_normal_equations(&projections, &derivatives, &tracks, scale);
                    let mut variants = vec![("dispatched".to_string(), normal_equations(&projections, &derivatives, &batched, scale))];
                    for w in Width::all().into_iter().filter(|w| w.runs_here()) {
                        variants.push((format!("{w:?}"), normal_equations_at(w, &projections, &derivatives, &batched, scale)));
                    }
                    for (name, (h, g)) in &variants {
                        assert_eq!(bits(h), bits(&h0), "J^T W J, {name}, {n} tracks, scale {scale:?}");
                        assert_eq!(bits(g), bits(&g0), "J^T W r, {name}, {n} tracks, scale {scale:?}");
                    }
                }
                counted[1] += tracks.iter().filter(|t| reference_jacobian(&projections, &derivatives, t).is_some()).count();
            }
        }
        // The comparison must have covered tracks that count and tracks that do not.
        let total: usize = 4 * [0, 1, 7, 8, 9, 30, 133].iter().sum::<usize>();
        assert!(counted.iter().all(|&c| c > total / 4 && c < total), "{counted:?} of {total}");
    }
}
