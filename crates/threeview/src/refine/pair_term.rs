//! The pair term of the joint refinement ([`crate::refine`]): one pair's normal-equation sums
//! `sum w v v^T`, `sum w r v` (9 x 9 and 9) over its selected matches, `r` each match's Sampson
//! error and `v` its gradient with respect to F ([`crate::sampson`]), which `refine/mod.rs` maps
//! onto the cameras' parameters through F's derivatives. The counterpart of the tracks'
//! `track_term.rs`.

use crate::sampson::sampson_with_gradient;
use crate::simd::wide_variants;
use nalgebra::{Matrix3, SMatrix, SVector, Vector3};

/// Matches of one pair as homogeneous vectors centred on the principal points.
pub(crate) struct CentredPair {
    pub(crate) a: Vec<Vector3<f64>>,
    pub(crate) b: Vec<Vector3<f64>>,
}

wide_variants! {
    /// One pair's `sum w v v^T` and `sum w r v` over its selected matches, `v = vec(dSampson/dF)`
    /// (column-major) and `w` the Cauchy weight (1 without `scale`).
    pub(crate) fn pair_normal_sums / pair_normal_sums_at(f: &Matrix3<f64>, pair: &CentredPair, sel: &[usize], scale: Option<f64>)
        -> (SMatrix<f64, 9, 9>, SVector<f64, 9>) = pair_normal_sums_arrays;
}

/// The sums on plain arrays, which vectorise over a column's nine entries. Each entry takes
/// nalgebra's `ger` / `axpy` operations, `m_ij = (w v_j) v_i + m_ij` and `b_i = (w r) v_i + b_i`
/// (their products and sums with 1 are exact, and a sum does not depend on its order of
/// operands), so the sums are bit for bit theirs (`pair_sums_are_nalgebras_bit_for_bit`).
#[inline(always)]
fn pair_normal_sums_arrays(f: &Matrix3<f64>, pair: &CentredPair, sel: &[usize], scale: Option<f64>) -> (SMatrix<f64, 9, 9>, SVector<f64, 9>) {
    let mut m = [[0.0; 9]; 9]; // m[j][i]: column j
    let mut b = [0.0; 9];
    for &idx in sel {
        let Some((r, grad)) = sampson_with_gradient(f, &pair.a[idx], &pair.b[idx]) else { continue };
        let w = scale.map_or(1.0, |s| 1.0 / (1.0 + r * r / (s * s)));
        let v: [f64; 9] = std::array::from_fn(|k| grad[(k % 3, k / 3)]); // column-major, as vec(F)
        for (column, &vj) in m.iter_mut().zip(&v) {
            let wv = w * vj;
            for (mij, &vi) in column.iter_mut().zip(&v) {
                *mij += wv * vi;
            }
        }
        let wr = w * r;
        for (bi, &vi) in b.iter_mut().zip(&v) {
            *bi += wr * vi;
        }
    }
    (SMatrix::from_fn(|i, j| m[j][i]), SVector::from_column_slice(&b))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sampson::tests::fundamental;
    use crate::simd::Width;

    #[test]
    fn pair_sums_are_nalgebras_bit_for_bit() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand::rngs::StdRng::seed_from_u64(5);
        let f = fundamental(0.3);
        let point = |rng: &mut rand::rngs::StdRng| Vector3::new(rng.random_range(-900.0..900.0), rng.random_range(-600.0..600.0), 1.0);
        let mut pair = CentredPair { a: (0..300).map(|_| point(&mut rng)).collect(), b: (0..300).map(|_| point(&mut rng)).collect() };
        // Zero coordinates (signed zeros in the products), and a match at the epipoles (a vanishing gradient).
        pair.a[3] = Vector3::new(0.0, -0.0, 1.0);
        pair.b[4] = Vector3::new(-0.0, 0.0, 1.0);
        let svd = f.svd(true, true);
        let (u, v_t) = (svd.u.unwrap(), svd.v_t.unwrap());
        pair.a[5] = v_t.row(2).transpose() / v_t[(2, 2)];
        pair.b[5] = u.column(2) / u[(2, 2)];
        let sel: Vec<usize> = (0..300).filter(|k| k % 7 != 2).collect();
        for scale in [None, Some(0.5), Some(2.0)] {
            let (mut m, mut b) = (SMatrix::<f64, 9, 9>::zeros(), SVector::<f64, 9>::zeros());
            for &idx in &sel {
                let Some((r, grad)) = sampson_with_gradient(&f, &pair.a[idx], &pair.b[idx]) else { continue };
                let w = scale.map_or(1.0, |s| 1.0 / (1.0 + r * r / (s * s)));
                let v = SVector::<f64, 9>::from_column_slice(grad.as_slice());
                m.ger(w, &v, &v, 1.0);
                b.axpy(w * r, &v, 1.0);
            }
            let (m2, b2) = pair_normal_sums(&f, &pair, &sel, scale);
            assert!(m.iter().zip(m2.iter()).chain(b.iter().zip(b2.iter())).all(|(x, y)| x.to_bits() == y.to_bits()), "{scale:?}");
            // Every instruction set this CPU runs gives the same bits.
            for w in Width::all().into_iter().filter(|w| w.runs_here()) {
                let (mw, bw) = pair_normal_sums_at(w, &f, &pair, &sel, scale);
                assert!(mw.iter().zip(m2.iter()).chain(bw.iter().zip(b2.iter())).all(|(x, y)| x.to_bits() == y.to_bits()), "{w:?}");
            }
        }
    }
}
