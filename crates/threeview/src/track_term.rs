//! The three-view tracks' term of the joint refinement ([`crate::epipolar`]): each track's point
//! is triangulated linearly from its three observations (Eq. 27) and its six reprojection
//! errors count under the Cauchy loss. The point is a function of the cameras, so its
//! Jacobian goes through the triangulation's normal equations ([`block_jacobian`]).
//!
//! Tracks are evaluated [`LANES`] at a time, as structure of arrays: every quantity of the
//! one-track computation becomes a [`Lanes`] of plain `[f64; LANES]` arithmetic, which LLVM
//! turns into vector instructions (AVX-512 or AVX2, chosen at run time; SSE2 otherwise).
//! Each lane performs exactly the IEEE operations, in the same order, that the one-track code
//! on nalgebra performed before this module existed: its products as `gemv` orders them (left to right over the
//! columns), its dots (`(a0 b0 + a2 b2) + (a1 b1 + a3 b3)` for four entries), its 3 x 3
//! `try_inverse` (cofactors) and `cholesky` / `solve`, and the `+=` onto zero of its sums.
//! Rust does not contract a product and a sum into an FMA, vector or not. Tracks the one-track
//! code rejected are rejected here too, and the 14 x 14 sums add the tracks one after another
//! in their order (vectorised over the matrix entries, never across tracks). So every result is
//! bit for bit that of the track-by-track loop, which the tests keep as their reference: a
//! change that only altered rounding here once flipped a weakly determined triplet's verdict.

use nalgebra::{Matrix3x4, SMatrix, SVector, Vector2};
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Most parameters a layout has (three focal lengths, two rotations, C1 on the sphere, C2).
pub(crate) const MAX_PARAMETERS: usize = 14;

/// Tracks per block: one AVX-512 register of f64.
const LANES: usize = 8;

/// `MAX_PARAMETERS` rounded up to whole [`Lanes`], for the sums over the matrix entries.
const PADDED: usize = MAX_PARAMETERS.div_ceil(LANES) * LANES;

/// The derivative of one view's centred projection matrix with respect to one parameter (each
/// parameter moves a single view, except the shared focal length, which has one entry per view).
pub(crate) struct ProjectionDerivative {
    pub parameter: usize,
    pub view: usize,
    pub dp: Matrix3x4<f64>,
}

/// One value per track of a block.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(C, align(64))]
struct Lanes([f64; LANES]);

impl Lanes {
    #[inline(always)]
    fn splat(v: f64) -> Lanes {
        Lanes([v; LANES])
    }

    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> Lanes {
        let mut out = self;
        for v in &mut out.0 {
            *v = f(*v);
        }
        out
    }

    #[inline(always)]
    fn zip(self, other: Lanes, f: impl Fn(f64, f64) -> f64) -> Lanes {
        let mut out = self;
        for (v, o) in out.0.iter_mut().zip(other.0) {
            *v = f(*v, o);
        }
        out
    }
}

macro_rules! lane_op {
    ($trait:ident, $method:ident, $op:tt) => {
        impl $trait for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $method(self, rhs: Lanes) -> Lanes {
                self.zip(rhs, |a, b| a $op b)
            }
        }
        impl $trait<f64> for Lanes {
            type Output = Lanes;
            #[inline(always)]
            fn $method(self, rhs: f64) -> Lanes {
                self.map(|a| a $op rhs)
            }
        }
        impl $trait<Lanes> for f64 {
            type Output = Lanes;
            #[inline(always)]
            fn $method(self, rhs: Lanes) -> Lanes {
                rhs.map(|b| self $op b)
            }
        }
    };
}
lane_op!(Add, add, +);
lane_op!(Sub, sub, -);
lane_op!(Mul, mul, *);
lane_op!(Div, div, /);

impl Neg for Lanes {
    type Output = Lanes;
    #[inline(always)]
    fn neg(self) -> Lanes {
        self.map(|a| -a)
    }
}

/// `((m0 x0 + m1 x1) + m2 x2)`: one row of nalgebra's `gemv` (a column at a time, each added
/// onto the sum of the previous ones).
#[inline(always)]
fn row3<M: Mul<Lanes, Output = Lanes>>(m: [M; 3], x: &[Lanes; 3]) -> Lanes {
    let [m0, m1, m2] = m;
    m0 * x[0] + m1 * x[1] + m2 * x[2]
}

/// A row of `M [x; 1]` for a 3 x 4 `M`, as `gemv` orders it (the last column times 1.0).
#[inline(always)]
fn row4(m: [f64; 4], x: &[Lanes; 3]) -> Lanes {
    row3([m[0], m[1], m[2]], x) + m[3] * 1.0
}

/// nalgebra's dot of two 4-vectors, `(a0 b0 + a2 b2) + (a1 b1 + a3 b3)`, with `b = [x; 1]`.
#[inline(always)]
fn dot4_h(a: &[Lanes; 4], x: &[Lanes; 3]) -> Lanes {
    (a[0] * x[0] + a[2] * x[2]) + (a[1] * x[1] + a[3] * 1.0)
}

/// nalgebra's dot of two 3-vectors, `(a0 b0 + a1 b1) + a2 b2`.
#[inline(always)]
fn dot3(a: &[Lanes; 3], b: &[Lanes; 3]) -> Lanes {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// A row `(x P_3 - P_c)` of Eq. (27) for the observed coordinate `x`, as `p.row(2) * x - p.row(c)`.
#[inline(always)]
fn equation_row(p: &Matrix3x4<f64>, c: usize, x: Lanes) -> [Lanes; 4] {
    let mut a = [x; 4];
    for (k, a) in a.iter_mut().enumerate() {
        *a = x * p[(2, k)] - p[(c, k)];
    }
    a
}

/// `M [x; 1]` for a 3 x 4 `M`.
#[inline(always)]
fn project(m: &Matrix3x4<f64>, x: &[Lanes; 3]) -> [Lanes; 3] {
    let mut q = *x;
    for (i, q) in q.iter_mut().enumerate() {
        *q = row4([m[(i, 0)], m[(i, 1)], m[(i, 2)], m[(i, 3)]], x);
    }
    q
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

/// Lane-wise `if mask { a } else { b }`.
#[inline(always)]
fn select(mask: &[bool; LANES], a: Lanes, b: Lanes) -> Lanes {
    let mut out = b;
    for l in 0..LANES {
        if mask[l] {
            out.0[l] = a.0[l];
        }
    }
    out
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
    // not `>= 0`.
    let mut positive = |d: &Lanes| {
        for (ok, d) in valid.iter_mut().zip(d.0) {
            *ok &= d != 0.0 && d >= 0.0;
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
        for l in 0..LANES {
            valid[l] &= q[2].0[l].abs() > 0.0 && x.iter().all(|x| x.0[l].is_finite());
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
    for l in 0..LANES {
        valid[l] &= q.iter().all(|q| q[2].0[l].abs() > 0.0) && x.iter().all(|x| x.0[l].is_finite());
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

/// The reprojection errors of the tracks that count, in their order (what the cost sums).
pub(crate) fn residuals(projections: &[Matrix3x4<f64>; 3], tracks: &Tracks) -> Vec<[f64; 6]> {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the instructions the function is compiled for.
            return unsafe { wide::residuals_avx512(projections, tracks) };
        }
        if is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            return unsafe { wide::residuals_avx2(projections, tracks) };
        }
    }
    residuals_lanes(projections, tracks)
}

/// `J^T W J` and `J^T W r` of the tracks' residuals, with the Cauchy weights
/// `1 / (1 + r^2/s^2)` of the iteratively reweighted problem (`None`: unweighted). Rows and
/// columns past the layout's parameters are zero.
pub(crate) fn normal_equations(
    projections: &[Matrix3x4<f64>; 3],
    derivatives: &[ProjectionDerivative],
    tracks: &Tracks,
    scale: Option<f64>,
) -> NormalEquations {
    #[cfg(target_arch = "x86_64")]
    {
        if is_x86_feature_detected!("avx512f") {
            // SAFETY: the CPU has the instructions the function is compiled for.
            return unsafe { wide::normal_equations_avx512(projections, derivatives, tracks, scale) };
        }
        if is_x86_feature_detected!("avx2") {
            // SAFETY: as above.
            return unsafe { wide::normal_equations_avx2(projections, derivatives, tracks, scale) };
        }
    }
    normal_equations_lanes(projections, derivatives, tracks, scale)
}

/// The lane code compiled for wider vectors. The variants differ in the instructions only, not
/// in the operations: their results are the same.
#[cfg(target_arch = "x86_64")]
mod wide {
    use super::*;

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn residuals_avx512(projections: &[Matrix3x4<f64>; 3], tracks: &Tracks) -> Vec<[f64; 6]> {
        residuals_lanes(projections, tracks)
    }

    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn residuals_avx2(projections: &[Matrix3x4<f64>; 3], tracks: &Tracks) -> Vec<[f64; 6]> {
        residuals_lanes(projections, tracks)
    }

    #[target_feature(enable = "avx512f")]
    pub(super) unsafe fn normal_equations_avx512(
        projections: &[Matrix3x4<f64>; 3],
        derivatives: &[ProjectionDerivative],
        tracks: &Tracks,
        scale: Option<f64>,
    ) -> NormalEquations {
        normal_equations_lanes(projections, derivatives, tracks, scale)
    }

    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn normal_equations_avx2(
        projections: &[Matrix3x4<f64>; 3],
        derivatives: &[ProjectionDerivative],
        tracks: &Tracks,
        scale: Option<f64>,
    ) -> NormalEquations {
        normal_equations_lanes(projections, derivatives, tracks, scale)
    }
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
    for block in &tracks.blocks {
        let bj = block_jacobian(projections, derivatives, block);
        for l in (0..LANES).filter(|&l| bj.valid[l]) {
            let r: [f64; 6] = bj.residuals.map(|r| r.0[l]);
            let w = r.map(|r| scale.map_or(1.0, |s| 1.0 / (1.0 + r * r / (s * s))));
            // This track's rows of J and of W J, padded with zeros to whole lanes.
            let mut jac = [[0.0; PADDED]; 6];
            let mut weighted = [[zero; HALVES]; 6];
            for k in 0..6 {
                for p in 0..MAX_PARAMETERS {
                    jac[k][p] = bj.jacobian[k][p].0[l];
                    weighted[k][p / LANES].0[p % LANES] = w[k] * jac[k][p];
                }
            }
            // `gemm_tr`: entry (i, j) += the dot of columns i of J and j of W J, a dot of six
            // entries (nalgebra's loop: onto zero, one after another), then added to the sum.
            for (i, hi) in h.iter_mut().enumerate() {
                for (half, hij) in hi.iter_mut().enumerate() {
                    let mut dot = zero;
                    for k in 0..6 {
                        dot = dot + jac[k][i] * weighted[k][half];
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
