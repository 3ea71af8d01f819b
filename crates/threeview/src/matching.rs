//! Exact mutual nearest-neighbour matching of descriptors (e.g. SIFT) with Lowe's ratio test.
//!
//! Squared distances `|a|^2 + |b|^2 - 2 a.b` come from one single-precision matrix product per
//! block of rows (`matrixmultiply`'s packed kernels), and vectorised passes over each row of it
//! finds every row's nearest and second-nearest column and every column's nearest row, so the
//! distance matrix is never stored whole: memory is `ROWS_PER_BLOCK x len(b)` floats per thread.
//! Blocks run in parallel (rayon).

use crate::error::{Error, Result};
use rayon::prelude::*;
use std::cell::RefCell;

/// Rows of `a` per matrix product: 256 x 12,000 columns is 12 MB per thread, large enough for
/// the product to run at its packed speed, small enough to stay out of the way of the caller.
const ROWS_PER_BLOCK: usize = 256;
/// Lanes of the minimum search: eight independent running minima, one AVX register.
const LANES: usize = 8;

/// Index pairs `[i, j]` such that `b[j]` is `a[i]`'s nearest neighbour (L2), nearer than `ratio`
/// times the second nearest, and `a[i]` is `b[j]`'s nearest neighbour. `a` and `b` hold `dim`
/// floats per descriptor, row-major. An exact tie for a row's nearest column or for a column's
/// nearest row is no match. Sorted by `i`.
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
        .map(|k| {
            let rows = k * ROWS_PER_BLOCK..((k + 1) * ROWS_PER_BLOCK).min(n);
            block(&a[rows.start * dim..rows.end * dim], b, dim, &norm_a[rows], &norm_b)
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
    // Two rows at a column's minimum tie for its nearest row: like a tie for a row's nearest
    // column, neither is a match.
    let mut per_column = vec![0u32; m];
    out.iter().for_each(|p| per_column[p[1]] += 1);
    out.retain(|p| per_column[p[1]] == 1);
    Ok(out)
}

/// One row's nearest column, its squared distance and the second smallest distance.
#[derive(Debug, Clone, Copy)]
struct Nearest {
    index: usize,
    first: f32,
    second: f32,
}

thread_local! {
    /// Each thread's block of products, reused from block to block and call to call.
    static PRODUCTS: RefCell<Vec<f32>> = const { RefCell::new(Vec::new()) };
}

/// The rows' nearest columns and the block's column minima of the distances.
fn block(a: &[f32], b: &[f32], dim: usize, norm_a: &[f32], norm_b: &[f32]) -> (Vec<Nearest>, Vec<f32>) {
    PRODUCTS.with_borrow_mut(|products| {
        let (rows, m) = (norm_a.len(), norm_b.len());
        products.resize(rows * m, 0.0);
        // SAFETY: the pointers and strides describe a (rows x dim) row-major a, b read as its
        // (dim x m) transpose, and the (rows x m) row-major output, all within their slices.
        unsafe {
            matrixmultiply::sgemm(rows, dim, m, 1.0, a.as_ptr(), dim as isize, 1, b.as_ptr(), 1, dim as isize, 0.0, products.as_mut_ptr(), m as isize, 1);
        }
        let mut column_min = vec![f32::INFINITY; m];
        let nearest = products[..rows * m].chunks_exact_mut(m).zip(norm_a).map(|(row, &na)| nearest_in_row(row, na, norm_b, &mut column_min)).collect();
        (nearest, column_min)
    })
}

/// Turns a row of products into squared distances, folds them into the column minima, and
/// returns the row's nearest column. Each step is one pass that the compiler vectorises.
fn nearest_in_row(row: &mut [f32], norm_a: f32, norm_b: &[f32], column_min: &mut [f32]) -> Nearest {
    for ((d, &nb), c) in row.iter_mut().zip(norm_b).zip(column_min.iter_mut()) {
        *d = *d * -2.0 + nb + norm_a;
        *c = if *d < *c { *d } else { *c };
    }
    let first = smallest(row);
    // The lowest column at the minimum, as an argmin gives; a tie for it makes the second
    // smallest equal to it, so the ratio test fails.
    let index = row.iter().position(|&d| d == first).unwrap_or(0);
    row[index] = f32::INFINITY;
    Nearest { index, first, second: smallest(row) }
}

/// The smallest value, over `LANES` running minima.
fn smallest(x: &[f32]) -> f32 {
    let mut lanes = [f32::INFINITY; LANES];
    let chunks = x.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        for (m, &v) in lanes.iter_mut().zip(chunk) {
            *m = if v < *m { v } else { *m };
        }
    }
    rest.iter().chain(&lanes).fold(f32::INFINITY, |m, &v| if v < m { v } else { m })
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
            let column: Vec<f64> = (0..n).map(|k| dist(k, j)).collect();
            let nearest_row = column.iter().copied().fold(f64::INFINITY, f64::min);
            let unique = column.iter().filter(|&&v| v == nearest_row).count() == 1;
            if first < (ratio as f64).powi(2) * d[1].0 && unique && column[i] == nearest_row {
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
    fn an_exact_tie_is_no_match() {
        // a[0]'s two nearest columns tie.
        let m = mutual_ratio_matches(&[0.0, 0.0, 5.0, 5.0], &[1.0, 0.0, 1.0, 0.0, 9.0, 9.0], 2, 0.99).expect("valid");
        assert!(m.iter().all(|p| p[0] != 0), "{m:?}");
        // b[0]'s two nearest rows tie (a duplicated descriptor); b[1] has one.
        let m = mutual_ratio_matches(&[0.0, 0.0, 0.0, 0.0, 7.0, 7.0], &[0.5, 0.0, 7.0, 7.5], 2, 0.8).expect("valid");
        assert_eq!(m, vec![[2, 1]]);
    }

    #[test]
    fn bad_input_is_named() {
        assert!(matches!(mutual_ratio_matches(&[1.0; 6], &[1.0; 4], 4, 0.8), Err(Error::InvalidInput { argument, .. }) if argument == "descriptors_a"));
        assert!(matches!(mutual_ratio_matches(&[f32::NAN; 4], &[1.0; 4], 2, 0.8), Err(Error::InvalidInput { argument, .. }) if argument == "descriptors_a"));
        assert!(matches!(mutual_ratio_matches(&[1.0; 4], &[1.0; 4], 2, 1.5), Err(Error::InvalidInput { argument, .. }) if argument == "ratio"));
        assert!(matches!(mutual_ratio_matches(&[1.0; 4], &[1.0; 4], 0, 0.8), Err(Error::InvalidInput { argument, .. }) if argument == "dim"));
    }
}
