//! Exact mutual nearest-neighbour matching of descriptors (e.g. SIFT) with Lowe's ratio test.
//!
//! Squared distances `|a|^2 + |b|^2 - 2 a.b` come from one single-precision matrix product per
//! block of rows (`matrixmultiply`'s packed kernels), and one branch-free pass over each block
//! finds every row's nearest and second-nearest column and every column's nearest row, so the
//! distance matrix is never stored whole: memory is `ROWS_PER_BLOCK x len(b)` floats per thread.
//! Blocks run in parallel (rayon).

use crate::error::{Error, Result};
use rayon::prelude::*;

/// Rows of `a` per matrix product: 256 x 12,000 columns is 12 MB per thread, large enough for
/// the product to run at its packed speed, small enough to stay out of the way of the caller.
const ROWS_PER_BLOCK: usize = 256;
/// Lanes of the minimum search: eight independent running minima, which the compiler keeps in
/// one AVX register each.
const LANES: usize = 8;

/// Index pairs `[i, j]` such that `b[j]` is `a[i]`'s nearest neighbour (L2), nearer than `ratio`
/// times the second nearest, and `a[i]` is `b[j]`'s nearest neighbour. `a` and `b` hold `dim`
/// floats per descriptor, row-major. Ties go to the lower index; an exact tie for the nearest
/// fails the ratio test. Sorted by `i`.
pub fn mutual_ratio_matches(a: &[f32], b: &[f32], dim: usize, ratio: f32) -> Result<Vec<[usize; 2]>> {
    validate(a, b, dim, ratio)?;
    let (n, m) = (a.len() / dim, b.len() / dim);
    if n < 2 || m < 2 {
        return Ok(Vec::new());
    }
    let norms = |x: &[f32]| -> Vec<f32> { x.chunks_exact(dim).map(|r| r.iter().map(|v| v * v).sum()).collect() };
    let (norm_a, norm_b) = (norms(a), norms(b));
    let blocks: Vec<(Vec<Nearest>, Vec<f32>)> = (0..n.div_ceil(ROWS_PER_BLOCK))
        .into_par_iter()
        .map_init(Vec::new, |products, k| {
            let rows = k * ROWS_PER_BLOCK..((k + 1) * ROWS_PER_BLOCK).min(n);
            block(&a[rows.start * dim..rows.end * dim], b, dim, &norm_a[rows], &norm_b, products)
        })
        .collect();
    let mut column_min = vec![f32::INFINITY; m];
    for (_, mins) in &blocks {
        column_min.iter_mut().zip(mins).for_each(|(c, v)| *c = c.min(*v));
    }
    let ratio2 = ratio * ratio;
    let mut out = Vec::new();
    for (i, near) in blocks.iter().flat_map(|(rows, _)| rows).enumerate() {
        // Squared distances may round below zero for near-identical descriptors.
        let (first, second) = (near.first.max(0.0), near.second.max(0.0));
        // a[i] is b[j]'s nearest row iff its distance is the column's minimum: the same float,
        // computed once for both.
        if first < ratio2 * second && near.first <= column_min[near.index] {
            out.push([i, near.index]);
        }
    }
    Ok(out)
}

/// One row's nearest column, its squared distance and the second smallest distance.
#[derive(Debug, Clone, Copy)]
struct Nearest {
    index: usize,
    first: f32,
    second: f32,
}

/// The rows' nearest columns and the block's column minima of the distances.
fn block(a: &[f32], b: &[f32], dim: usize, norm_a: &[f32], norm_b: &[f32], products: &mut Vec<f32>) -> (Vec<Nearest>, Vec<f32>) {
    let (rows, m) = (norm_a.len(), norm_b.len());
    products.resize(rows * m, 0.0);
    // SAFETY: the pointers and strides describe a (rows x dim) row-major a, b read as its
    // (dim x m) transpose, and the (rows x m) row-major output, all within their slices.
    unsafe {
        matrixmultiply::sgemm(rows, dim, m, 1.0, a.as_ptr(), dim as isize, 1, b.as_ptr(), 1, dim as isize, 0.0, products.as_mut_ptr(), m as isize, 1);
    }
    let mut column_min = vec![f32::INFINITY; m];
    let nearest = products
        .chunks_exact_mut(m)
        .zip(norm_a)
        .map(|(row, &na)| {
            let mut lanes = Lanes::new();
            let (whole, rest) = (m / LANES * LANES, m % LANES);
            for (c, (chunk, mins)) in row[..whole].chunks_exact(LANES).zip(column_min.chunks_exact_mut(LANES)).enumerate() {
                let d: [f32; LANES] = std::array::from_fn(|l| chunk[l] * -2.0 + norm_b[c * LANES + l] + na);
                lanes.push(&d, (c * LANES) as u32);
                mins.iter_mut().zip(&d).for_each(|(c, v)| *c = c.min(*v));
            }
            for j in whole..whole + rest {
                let d = row[j] * -2.0 + norm_b[j] + na;
                lanes.push_one(d, j as u32, 0);
                column_min[j] = column_min[j].min(d);
            }
            lanes.merge()
        })
        .collect();
    (nearest, column_min)
}

/// Running smallest and second-smallest distance per lane, with the smallest's column.
struct Lanes {
    first: [f32; LANES],
    second: [f32; LANES],
    index: [u32; LANES],
}

impl Lanes {
    fn new() -> Self {
        Lanes { first: [f32::INFINITY; LANES], second: [f32::INFINITY; LANES], index: [u32::MAX; LANES] }
    }

    #[inline(always)]
    fn push(&mut self, d: &[f32; LANES], start: u32) {
        for l in 0..LANES {
            self.push_one(d[l], start + l as u32, l);
        }
    }

    #[inline(always)]
    fn push_one(&mut self, d: f32, j: u32, l: usize) {
        let nearer = d < self.first[l];
        self.second[l] = if nearer { self.first[l] } else { self.second[l].min(d) };
        self.index[l] = if nearer { j } else { self.index[l] };
        self.first[l] = if nearer { d } else { self.first[l] };
    }

    /// The row's nearest over all lanes (ties to the lower column) and its second smallest.
    fn merge(&self) -> Nearest {
        let mut best = 0;
        for l in 1..LANES {
            if self.first[l] < self.first[best] || (self.first[l] == self.first[best] && self.index[l] < self.index[best]) {
                best = l;
            }
        }
        let second = (0..LANES).filter(|&l| l != best).map(|l| self.first[l]).fold(self.second[best], f32::min);
        Nearest { index: self.index[best] as usize, first: self.first[best], second }
    }
}

fn validate(a: &[f32], b: &[f32], dim: usize, ratio: f32) -> Result<()> {
    if dim == 0 {
        return Err(Error::invalid("dim", "descriptors need at least one value"));
    }
    for (name, d) in [("descriptors_a", a), ("descriptors_b", b)] {
        if d.len() % dim != 0 {
            return Err(Error::invalid(name, format!("{} values are not rows of {dim}", d.len())));
        }
        if u32::try_from(d.len() / dim).is_err() {
            return Err(Error::invalid(name, format!("{} descriptors, at most {} are supported", d.len() / dim, u32::MAX)));
        }
        if !d.iter().all(|v| v.is_finite()) {
            return Err(Error::invalid(name, "contain NaN or infinite values"));
        }
    }
    if !(ratio > 0.0 && ratio <= 1.0) {
        return Err(Error::invalid("ratio", format!("must be in (0, 1], got {ratio}")));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::rngs::StdRng;
    use rand::{Rng, SeedableRng};

    /// The definition, one pair at a time in double precision.
    fn brute_force(a: &[f32], b: &[f32], dim: usize, ratio: f32) -> Vec<[usize; 2]> {
        let dist = |i: usize, j: usize| -> f64 {
            a[i * dim..(i + 1) * dim].iter().zip(&b[j * dim..(j + 1) * dim]).map(|(x, y)| ((x - y) as f64).powi(2)).sum()
        };
        let (n, m) = (a.len() / dim, b.len() / dim);
        let mut out = Vec::new();
        for i in 0..n {
            let mut d: Vec<(f64, usize)> = (0..m).map(|j| (dist(i, j), j)).collect();
            d.sort_by(|x, y| x.0.total_cmp(&y.0));
            let (first, j) = d[0];
            let column_best = (0..n).map(|k| (dist(k, j), k)).min_by(|x, y| x.0.total_cmp(&y.0)).expect("rows").1;
            if first < (ratio as f64).powi(2) * d[1].0 && column_best == i {
                out.push([i, j]);
            }
        }
        out
    }

    #[test]
    fn the_matches_are_those_of_the_definition() {
        let mut rng = StdRng::seed_from_u64(3);
        let dim = 16;
        // Integer-valued like OpenCV's SIFT, with b a noisy permuted copy of part of a, plus
        // clutter, and sizes that are not multiples of the block or the lanes.
        let n = 700;
        let a: Vec<f32> = (0..n * dim).map(|_| rng.random_range(0..60) as f32).collect();
        let mut b = Vec::new();
        for i in (0..n).rev().step_by(2) {
            b.extend(a[i * dim..(i + 1) * dim].iter().map(|v| v + rng.random_range(-2..=2) as f32));
        }
        b.extend((0..123 * dim).map(|_| rng.random_range(0..60) as f32));
        let ours = mutual_ratio_matches(&a, &b, dim, 0.8).expect("valid");
        assert!(ours.len() > 250, "{} matches", ours.len());
        assert_eq!(ours, brute_force(&a, &b, dim, 0.8));
    }

    #[test]
    fn an_exact_tie_fails_the_ratio_test() {
        let a = [0.0, 0.0, 5.0, 5.0];
        let b = [1.0, 0.0, 1.0, 0.0, 9.0, 9.0];
        let m = mutual_ratio_matches(&a, &b, 2, 0.99).expect("valid");
        assert!(m.iter().all(|p| p[0] != 0), "{m:?}");
    }

    #[test]
    fn bad_input_is_named() {
        assert!(matches!(mutual_ratio_matches(&[1.0; 6], &[1.0; 4], 4, 0.8), Err(Error::InvalidInput { argument, .. }) if argument == "descriptors_a"));
        assert!(matches!(mutual_ratio_matches(&[f32::NAN; 4], &[1.0; 4], 2, 0.8), Err(Error::InvalidInput { argument, .. }) if argument == "descriptors_a"));
        assert!(matches!(mutual_ratio_matches(&[1.0; 4], &[1.0; 4], 2, 1.5), Err(Error::InvalidInput { argument, .. }) if argument == "ratio"));
        assert!(matches!(mutual_ratio_matches(&[1.0; 4], &[1.0; 4], 0, 0.8), Err(Error::InvalidInput { argument, .. }) if argument == "dim"));
    }
}
