//! The nearest-neighbour search for byte-valued descriptors (OpenCV's SIFT stores integers
//! 0..=255 as floats) in 8-bit integer arithmetic, on CPUs with AVX-512 VNNI.
//!
//! `vpdpbusd` multiplies 64 unsigned bytes by 64 signed bytes and adds each group of four
//! products into one of 16 int32 lanes: 64 multiply-adds per instruction, four times the
//! float32 FMA's 16. Its second operand is signed, so `a` is shifted to `a - 128` and
//! `a.b = b.(a - 128) + 128 sum(b)`. Every sum is an exact integer, and for up to 128 values per
//! descriptor so is every step of the float path's `|a|^2 + |b|^2 - 2 a.b` (below 2^24): both
//! paths give the same distances, hence the same matches.
//!
//! Each tile of `ROWS` rows by `PANELS` x 16 columns keeps its products in registers and folds
//! its distances at once into each row's running nearest and second-nearest (per lane) and
//! the columns' minima, so no distance matrix is written to memory. `b` is packed once into
//! panels of 16 columns, four consecutive values of a column per lane, the layout `vpdpbusd`
//! reads; rows of `a` are broadcast four values at a time.

use super::nearest::Nearest;
use rayon::prelude::*;
use std::arch::x86_64::*;

/// Rows per tile: `ROWS x PANELS` accumulators plus `PANELS` panel registers and one
/// broadcast fit in the 32 vector registers.
const ROWS: usize = 12;
/// Panels of 16 columns per tile.
const PANELS: usize = 2;
const LANES: usize = 16;
const TILE_COLUMNS: usize = PANELS * LANES;
/// Row groups per parallel task: enough work per task to amortise its column minima.
const GROUPS_PER_TASK: usize = 16;
/// Distance of padding rows and columns: above any real one (below 2^24, `usable` checks it),
/// and twice it does not overflow.
const FAR: i32 = 1 << 29;

/// Whether this CPU has the instructions.
pub(super) fn available() -> bool {
    is_x86_feature_detected!("avx512f") && is_x86_feature_detected!("avx512bw") && is_x86_feature_detected!("avx512vnni")
}

/// Whether every value is an integer in 0..=255 and `dim` is small enough (SIFT's 128 is) that
/// the float path's `|b|^2 - 2 a.b` is exact too, so that both paths give the same matches.
pub(super) fn usable(a: &[f32], b: &[f32], dim: usize) -> bool {
    let byte = |v: &f32| (0.0..=255.0).contains(v) && v.fract() == 0.0;
    2 * dim * 255 * 255 < 1 << 24 && a.iter().all(byte) && b.iter().all(byte)
}

/// Each row's nearest column and second-nearest distance, and each column's minimum distance,
/// exactly as the float path computes them. Requires [`available`] and [`usable`].
pub(super) fn nearest(a: &[f32], b: &[f32], dim: usize) -> (Vec<Nearest>, Vec<f32>) {
    let (n, m) = (a.len() / dim, b.len() / dim);
    let words = dim.div_ceil(4);
    let panels = m.div_ceil(TILE_COLUMNS) * PANELS;
    let packed = pack_columns(b, dim, words, panels);
    // dist = |a|^2 + (|b|^2 - 256 sum(b)) - 2 b.(a - 128); padding columns are FAR away.
    let mut column_bias = vec![FAR; panels * LANES];
    for (j, col) in b.chunks_exact(dim).enumerate() {
        column_bias[j] = col.iter().map(|&v| (v * v) as i32 - 256 * v as i32).sum();
    }
    let groups = n.div_ceil(ROWS);
    let rows = shifted_rows(a, dim, words, groups);
    let mut norm_a = vec![FAR; groups * ROWS];
    for (i, row) in a.chunks_exact(dim).enumerate() {
        norm_a[i] = row.iter().map(|&v| (v * v) as i32).sum();
    }
    let tasks: Vec<(Vec<Nearest>, Vec<i32>)> = (0..groups.div_ceil(GROUPS_PER_TASK))
        .into_par_iter()
        .map(|t| {
            let mut column_min = vec![i32::MAX; panels * LANES];
            let mut nearest = Vec::with_capacity(GROUPS_PER_TASK * ROWS);
            for g in t * GROUPS_PER_TASK..((t + 1) * GROUPS_PER_TASK).min(groups) {
                let block = g * ROWS..(g + 1) * ROWS;
                // SAFETY: the caller checked `available()`.
                let found = unsafe { row_group(&rows[block.start * words..block.end * words], words, &packed, &column_bias, &norm_a[block], &mut column_min) };
                nearest.extend(found);
            }
            (nearest, column_min)
        })
        .collect();
    let mut column_min = vec![i32::MAX; m];
    for (_, mins) in &tasks {
        column_min.iter_mut().zip(mins).for_each(|(c, &v)| *c = (*c).min(v));
    }
    let nearest = tasks.into_iter().flat_map(|(rows, _)| rows).take(n).collect();
    (nearest, column_min.into_iter().map(|v| v as f32).collect())
}

/// `b` as tiles of `PANELS` x 16 columns: for each group of four values, the tile's panels of
/// 16 columns x 4 bytes (64 bytes, one register), so that a tile reads one contiguous stream.
/// Missing columns and values are zero, adding nothing to a product.
fn pack_columns(b: &[f32], dim: usize, words: usize, panels: usize) -> Vec<u8> {
    let mut packed = vec![0u8; panels * words * 64];
    for (j, col) in b.chunks_exact(dim).enumerate() {
        let (tile, panel, lane) = (j / TILE_COLUMNS, j % TILE_COLUMNS / LANES, j % LANES);
        for (k, &v) in col.iter().enumerate() {
            packed[((tile * words + k / 4) * PANELS + panel) * 64 + lane * 4 + k % 4] = v as u8;
        }
    }
    packed
}

/// `a - 128` as signed bytes, four per little-endian word, in groups of `ROWS` rows: for each
/// word, the group's `ROWS` rows (missing rows zero).
fn shifted_rows(a: &[f32], dim: usize, words: usize, groups: usize) -> Vec<i32> {
    let mut out = vec![0i32; groups * words * ROWS];
    for (i, row) in a.chunks_exact(dim).enumerate() {
        for (w, quad) in row.chunks(4).enumerate() {
            let mut bytes = [0u8; 4];
            for (byte, &v) in bytes.iter_mut().zip(quad) {
                *byte = (v as i32 - 128) as i8 as u8;
            }
            out[((i / ROWS) * words + w) * ROWS + i % ROWS] = i32::from_le_bytes(bytes);
        }
    }
    out
}

/// One group of `ROWS` rows (`words x ROWS` row words) against every column: their nearest
/// columns, and the group's distances folded into `column_min`.
#[target_feature(enable = "avx512f,avx512bw,avx512vnni")]
fn row_group(rows: &[i32], words: usize, packed: &[u8], column_bias: &[i32], norm_a: &[i32], column_min: &mut [i32]) -> [Nearest; ROWS] {
    let mut first = [_mm512_set1_epi32(i32::MAX); ROWS];
    let mut second = [_mm512_set1_epi32(i32::MAX); ROWS];
    let mut index = [_mm512_setzero_si512(); ROWS];
    let lane_index = _mm512_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 13, 14, 15);
    let tiles = packed.chunks_exact(words * PANELS * 64).zip(column_bias.chunks_exact(TILE_COLUMNS)).zip(column_min.chunks_exact_mut(TILE_COLUMNS));
    for (tile, ((panels, bias), minimum)) in tiles.enumerate() {
        let mut acc = [[_mm512_setzero_si512(); PANELS]; ROWS];
        for (quads, stream) in rows.chunks_exact(ROWS).zip(panels.chunks_exact(PANELS * 64)) {
            // SAFETY: each of the PANELS loads reads 64 bytes inside `stream`.
            let panel: [__m512i; PANELS] = std::array::from_fn(|p| unsafe { _mm512_loadu_si512(stream[p * 64..].as_ptr().cast()) });
            for (acc_r, &quad) in acc.iter_mut().zip(quads) {
                let quad = _mm512_set1_epi32(quad);
                for (sum, &reg) in acc_r.iter_mut().zip(&panel) {
                    *sum = _mm512_dpbusd_epi32(*sum, reg, quad);
                }
            }
        }
        for (p, (bias, minimum)) in bias.chunks_exact(LANES).zip(minimum.chunks_exact_mut(LANES)).enumerate() {
            let columns = _mm512_add_epi32(lane_index, _mm512_set1_epi32((tile * TILE_COLUMNS + p * LANES) as i32));
            // SAFETY: `bias` and `minimum` hold 16 int32 each.
            let bias = unsafe { _mm512_loadu_si512(bias.as_ptr().cast()) };
            let mut lowest = unsafe { _mm512_loadu_si512(minimum.as_ptr().cast()) };
            for r in 0..ROWS {
                let d = _mm512_sub_epi32(_mm512_add_epi32(bias, _mm512_set1_epi32(norm_a[r])), _mm512_slli_epi32::<1>(acc[r][p]));
                // Per lane: the smallest and second-smallest distance, the first column at the
                // smallest (columns come in increasing order, so a later tie keeps it).
                let nearer = _mm512_cmplt_epi32_mask(d, first[r]);
                second[r] = _mm512_min_epi32(second[r], _mm512_max_epi32(first[r], d));
                first[r] = _mm512_min_epi32(first[r], d);
                index[r] = _mm512_mask_blend_epi32(nearer, index[r], columns);
                lowest = _mm512_min_epi32(lowest, d);
            }
            unsafe { _mm512_storeu_si512(minimum.as_mut_ptr().cast(), lowest) };
        }
    }
    std::array::from_fn(|r| lanes_to_nearest(first[r], second[r], index[r]))
}

/// The row's nearest column over the lanes: the lowest column at the smallest distance; the
/// second-nearest distance is that lane's second or another lane's first (equal to the first
/// on a tie, as the float path gives).
#[target_feature(enable = "avx512f")]
fn lanes_to_nearest(first: __m512i, second: __m512i, index: __m512i) -> Nearest {
    let (mut f, mut s, mut ix) = ([0i32; LANES], [0i32; LANES], [0i32; LANES]);
    // SAFETY: each array holds 16 int32.
    unsafe {
        _mm512_storeu_si512(f.as_mut_ptr().cast(), first);
        _mm512_storeu_si512(s.as_mut_ptr().cast(), second);
        _mm512_storeu_si512(ix.as_mut_ptr().cast(), index);
    }
    let best = (0..LANES).min_by_key(|&l| (f[l], ix[l])).unwrap_or(0);
    let other = (0..LANES).filter(|&l| l != best).map(|l| f[l]).min().unwrap_or(i32::MAX);
    Nearest { index: ix[best] as usize, first: f[best] as f32, second: s[best].min(other) as f32 }
}
