//! Eight tracks' values as one [`Lanes`] of plain `[f64; LANES]` arithmetic, and the few
//! matrix-vector operations of the track term on them, each in the order of the nalgebra
//! operation it reproduces (`gemv`'s column after column, `dot`'s pairing), so that each lane
//! computes the bits of the one-track code. Plain arrays rather than `std::arch` intrinsics:
//! one source for every instruction set, and it reads like the one-track code.

use nalgebra::Matrix3x4;
use std::ops::{Add, Div, Mul, Neg, Sub};

/// Tracks per block: one AVX-512 register of f64.
pub(super) const LANES: usize = 8;

/// One value per track of a block.
#[derive(Clone, Copy)]
#[repr(C, align(64))]
pub(super) struct Lanes(pub(super) [f64; LANES]);

impl Lanes {
    #[inline(always)]
    pub(super) fn splat(v: f64) -> Lanes {
        Lanes([v; LANES])
    }

    #[inline(always)]
    pub(super) fn map(self, f: impl Fn(f64) -> f64) -> Lanes {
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
pub(super) fn row3<M: Mul<Lanes, Output = Lanes>>(m: [M; 3], x: &[Lanes; 3]) -> Lanes {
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
pub(super) fn dot4_h(a: &[Lanes; 4], x: &[Lanes; 3]) -> Lanes {
    (a[0] * x[0] + a[2] * x[2]) + (a[1] * x[1] + a[3] * 1.0)
}

/// nalgebra's dot of two 3-vectors, `(a0 b0 + a1 b1) + a2 b2`.
#[inline(always)]
pub(super) fn dot3(a: &[Lanes; 3], b: &[Lanes; 3]) -> Lanes {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// A row `(x P_3 - P_c)` of Eq. (27) for the observed coordinate `x`, as `p.row(2) * x - p.row(c)`.
#[inline(always)]
pub(super) fn equation_row(p: &Matrix3x4<f64>, c: usize, x: Lanes) -> [Lanes; 4] {
    let mut a = [x; 4];
    for (k, a) in a.iter_mut().enumerate() {
        *a = x * p[(2, k)] - p[(c, k)];
    }
    a
}

/// `M [x; 1]` for a 3 x 4 `M`.
#[inline(always)]
pub(super) fn project(m: &Matrix3x4<f64>, x: &[Lanes; 3]) -> [Lanes; 3] {
    let mut q = *x;
    for (i, q) in q.iter_mut().enumerate() {
        *q = row4([m[(i, 0)], m[(i, 1)], m[(i, 2)], m[(i, 3)]], x);
    }
    q
}

/// Lane-wise `if mask { a } else { b }`.
#[inline(always)]
pub(super) fn select(mask: &[bool; LANES], a: Lanes, b: Lanes) -> Lanes {
    let mut out = b;
    for (l, &m) in mask.iter().enumerate() {
        if m {
            out.0[l] = a.0[l];
        }
    }
    out
}
