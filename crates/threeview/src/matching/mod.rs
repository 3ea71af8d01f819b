//! Exact mutual nearest-neighbour matching of descriptors (e.g. SIFT) with Lowe's ratio test.
//!
//! Two exact searches give the same nearest and second-nearest distances:
//! - byte-valued descriptors (OpenCV's SIFT) on CPUs with AVX-512 VNNI: 8-bit integer products
//!   folded into the running minima in registers ([`bytes`]);
//! - otherwise squared distances `|a|^2 + |b|^2 - 2 a.b` from one single-precision matrix
//!   product per block of rows (`matrixmultiply`'s packed kernels), and vectorised passes over
//!   each row of it for every row's nearest and second-nearest column and every column's
//!   nearest row; memory is `ROWS_PER_BLOCK x len(b)` floats per thread.
//!
//! Blocks of rows run in parallel (rayon).

use crate::error::{Error, Result};
use rayon::prelude::*;
use std::cell::RefCell;

#[cfg(target_arch = "x86_64")]
mod bytes;
mod nearest;

use nearest::Nearest;

/// Rows of `a` per matrix product: 256 x 12,000 columns is 12 MB per thread, large enough for
/// the product to run at its packed speed, small enough to stay out of the way of the caller.
const ROWS_PER_BLOCK: usize = 256;
/// Lanes of the minimum search: eight independent running minima, one AVX register.
const LANES: usize = 8;

/// Which search computes the distances.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Search {
    /// Single-precision matrix products.
    Float,
    /// 8-bit integer products (byte-valued descriptors, AVX-512 VNNI).
    #[cfg(target_arch = "x86_64")]
    Bytes,
}

/// Index pairs `[i, j]` such that `b[j]` is `a[i]`'s nearest neighbour (L2), nearer than `ratio`
/// times the second nearest, and `a[i]` is `b[j]`'s nearest neighbour. `a` and `b` hold `dim`
/// floats per descriptor, row-major. An exact tie for a row's nearest column or for a column's
/// nearest row is no match. Sorted by `i`.
pub fn mutual_ratio_matches(a: &[f32], b: &[f32], dim: usize, ratio: f32) -> Result<Vec<[usize; 2]>> {
    matches_by(a, b, dim, ratio, fastest_search(a, b, dim))
}

/// The integer search where it applies and is exact, else the float one.
#[cfg_attr(not(target_arch = "x86_64"), allow(unused_variables))]
fn fastest_search(a: &[f32], b: &[f32], dim: usize) -> Search {
    #[cfg(target_arch = "x86_64")]
    if dim > 0 && bytes::available() && bytes::usable(a, b, dim) {
        return Search::Bytes;
    }
    Search::Float
}

/// The matches found by the given search.
fn matches_by(a: &[f32], b: &[f32], dim: usize, ratio: f32, search: Search) -> Result<Vec<[usize; 2]>> {
    validate(a, b, dim, ratio)?;
    let (n, m) = (a.len() / dim, b.len() / dim);
    if n < 2 || m < 2 {
        return Ok(Vec::new());
    }
    let (rows, column_min) = match search {
        #[cfg(target_arch = "x86_64")]
        Search::Bytes => bytes::nearest(a, b, dim),
        Search::Float => float_nearest(a, b, dim),
    };
    let ratio2 = ratio * ratio;
    let mut out = Vec::new();
    for (i, near) in rows.iter().enumerate() {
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

/// Every row's nearest column and each column's minimum distance, by matrix products.
fn float_nearest(a: &[f32], b: &[f32], dim: usize) -> (Vec<Nearest>, Vec<f32>) {
    let n = a.len() / dim;
    let norms = |x: &[f32]| -> Vec<f32> { x.chunks_exact(dim).map(|r| r.iter().map(|v| v * v).sum()).collect() };
    let (norm_a, norm_b) = (norms(a), norms(b));
    let blocks: Vec<(Vec<Nearest>, Vec<f32>)> = (0..n.div_ceil(ROWS_PER_BLOCK))
        .into_par_iter()
        .map(|k| {
            let rows = k * ROWS_PER_BLOCK..((k + 1) * ROWS_PER_BLOCK).min(n);
            block(&a[rows.start * dim..rows.end * dim], b, dim, &norm_a[rows], &norm_b)
        })
        .collect();
    let mut column_min = vec![f32::INFINITY; norm_b.len()];
    for (_, mins) in &blocks {
        column_min.iter_mut().zip(mins).for_each(|(c, v)| *c = c.min(*v));
    }
    (blocks.into_iter().flat_map(|(rows, _)| rows).collect(), column_min)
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

    /// SIFT-like bytes: `b` a noisy permuted copy of part of `a` plus clutter, with duplicated
    /// descriptors (exact ties) in both, sizes that are not multiples of any tile.
    fn sift_like(rng: &mut StdRng, n: usize, dim: usize) -> (Vec<f32>, Vec<f32>) {
        let mut a: Vec<f32> = (0..n * dim).map(|_| rng.random_range(0..=255) as f32).collect();
        if n > 5 {
            a.copy_within(0..dim, 5 * dim);
        }
        let mut b = Vec::new();
        for i in (0..n).rev().step_by(3) {
            b.extend(a[i * dim..(i + 1) * dim].iter().map(|v| (v + rng.random_range(-20..=20) as f32).clamp(0.0, 255.0)));
        }
        b.extend((0..157 * dim).map(|_| rng.random_range(0..=255) as f32));
        b.copy_within(dim..2 * dim, 7 * dim);
        (a, b)
    }

    #[test]
    fn both_searches_give_the_same_matches() {
        let mut rng = StdRng::seed_from_u64(11);
        for (n, dim) in [(1001, 128), (37, 128), (250, 5), (3, 1)] {
            let (a, b) = sift_like(&mut rng, n, dim);
            let search = fastest_search(&a, &b, dim);
            #[cfg(target_arch = "x86_64")]
            assert_eq!(search == Search::Bytes, bytes::available(), "n {n}, dim {dim}");
            let float = matches_by(&a, &b, dim, 0.8, Search::Float).expect("valid");
            assert_eq!(matches_by(&a, &b, dim, 0.8, search).expect("valid"), float, "n {n}, dim {dim}");
            if n > 100 {
                assert!(float.len() > n / 10, "{} matches", float.len());
                assert_eq!(float, brute_force(&a, &b, dim, 0.8));
            }
        }
    }

    #[test]
    fn only_exact_byte_values_take_the_integer_search() {
        let mut rng = StdRng::seed_from_u64(12);
        let (mut a, b) = sift_like(&mut rng, 50, 128);
        a[17] = 3.5;
        assert_eq!(fastest_search(&a, &b, 128), Search::Float);
        a[17] = 256.0;
        assert_eq!(fastest_search(&a, &b, 128), Search::Float);
        // Bytes, but too many values per descriptor for the float path to be exact.
        let long: Vec<f32> = (0..400).map(|k| (k % 256) as f32).collect();
        assert_eq!(fastest_search(&long, &long, 200), Search::Float);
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
