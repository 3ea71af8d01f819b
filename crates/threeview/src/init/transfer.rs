//! Transfer matching: pair matches completed into three-view tracks, guided by the cameras.
//!
//! Each match (a, b) of a pair whose keypoints have no match in the third image c is
//! triangulated, projected into c and matched to the keypoint of c within `TRANSFER_RADIUS` x
//! the inlier threshold whose descriptor is nearest a's, when it is `TRANSFER_RATIO` times
//! nearer than the next keypoint there and no farther than the pair's
//! `TRANSFER_DISTANCE_PERCENTILE`-th match distance. Repeated texture (castle-P19's windows)
//! defeats the unguided ratio test between the views, but rarely within a few pixels of a
//! predicted position.

use super::input::Descriptors;
use crate::error::{Error, Result};
use crate::views::{Camera, PAIRS};
use crate::triangulation::{depth, project, triangulate};
use std::collections::{HashMap, HashSet};

/// Search radius around the predicted position, in units of the inlier threshold.
pub const TRANSFER_RADIUS: f64 = 3.0;
/// The nearest descriptor in the radius must be this many times nearer than the next.
pub const TRANSFER_RATIO: f32 = 0.9;
/// ... and no farther than this percentile of the pair's own match distances.
pub const TRANSFER_DISTANCE_PERCENTILE: f64 = 90.0;

fn distance(d: &Descriptors<'_>, i: usize, e: &Descriptors<'_>, j: usize) -> f32 {
    let (a, b) = (&d.data[i * d.dim..(i + 1) * d.dim], &e.data[j * e.dim..(j + 1) * e.dim]);
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt()
}

/// numpy's default (linear) percentile of unsorted values.
fn percentile(mut v: Vec<f32>, q: f64) -> f32 {
    if v.is_empty() {
        return f32::INFINITY;
    }
    v.sort_by(f32::total_cmp);
    let pos = q / 100.0 * (v.len() - 1) as f64;
    let (lo, frac) = (pos.floor() as usize, (pos - pos.floor()) as f32);
    let hi = (lo + 1).min(v.len() - 1);
    v[lo] + (v[hi] - v[lo]) * frac
}

/// Keypoints of one image bucketed by cells of the search radius.
struct Grid {
    cell: f64,
    buckets: HashMap<(i64, i64), Vec<usize>>,
}

impl Grid {
    fn new(points: &[[f64; 2]], cell: f64) -> Self {
        let mut buckets: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (k, p) in points.iter().enumerate() {
            buckets.entry(((p[0] / cell).floor() as i64, (p[1] / cell).floor() as i64)).or_default().push(k);
        }
        Grid { cell, buckets }
    }

    /// Keypoints within the radius of `q`, in index order.
    fn near(&self, points: &[[f64; 2]], q: [f64; 2]) -> Vec<usize> {
        let (cx, cy) = ((q[0] / self.cell).floor() as i64, (q[1] / self.cell).floor() as i64);
        let mut out: Vec<usize> = (-1..=1)
            .flat_map(|dx| (-1..=1).map(move |dy| (cx + dx, cy + dy)))
            .filter_map(|c| self.buckets.get(&c))
            .flatten()
            .copied()
            .filter(|&k| (points[k][0] - q[0]).hypot(points[k][1] - q[1]) < self.cell)
            .collect();
        out.sort_unstable();
        out
    }
}

/// Per pair (01, 02, 12), the keypoint index pairs that complete `matches` into three-view
/// tracks (none conflicts with a given match of that pair or with another added one).
pub fn transfer_matches(
    cameras: &[Camera; 3],
    keypoints: &[&[[f64; 2]]; 3],
    descriptors: &[Descriptors<'_>; 3],
    matches: &[&[[usize; 2]]; 3],
    inlier_px: f64,
) -> Result<[Vec<[usize; 2]>; 3]> {
    if !(inlier_px.is_finite() && inlier_px > 0.0) {
        return Err(Error::invalid("inlier_px", format!("{inlier_px} must be positive and finite")));
    }
    let radius = TRANSFER_RADIUS * inlier_px;
    let projections = cameras.map(|c| c.projection());
    // matched[v][w]: keypoints of image v matched to image w.
    let mut matched: [[HashSet<usize>; 3]; 3] = Default::default();
    for (m, &(i, j)) in matches.iter().zip(PAIRS.iter()) {
        matched[i][j].extend(m.iter().map(|r| r[0]));
        matched[j][i].extend(m.iter().map(|r| r[1]));
    }
    let grids = [0, 1, 2].map(|v| Grid::new(keypoints[v], radius));
    let mut triples: Vec<[usize; 3]> = Vec::new();
    for (m, &(a, b)) in matches.iter().zip(PAIRS.iter()) {
        let c = 3 - a - b;
        // Free matches in front of all three cameras, with their predicted position in c.
        let mut free: Vec<([usize; 2], [f64; 2])> = Vec::new();
        for r in m.iter() {
            if matched[a][c].contains(&r[0]) || matched[b][c].contains(&r[1]) {
                continue;
            }
            let mut obs = [None; 3];
            obs[a] = Some(keypoints[a][r[0]]);
            obs[b] = Some(keypoints[b][r[1]]);
            let Some(x) = triangulate(&projections, &obs) else { continue };
            if [a, b, c].iter().all(|&v| depth(&cameras[v], &x) > 0.0) {
                free.push((*r, project(&cameras[c], &x)));
            }
        }
        if free.is_empty() || keypoints[c].is_empty() {
            continue;
        }
        let limit = percentile(free.iter().map(|(r, _)| distance(&descriptors[a], r[0], &descriptors[b], r[1])).collect(), TRANSFER_DISTANCE_PERCENTILE);
        for (r, predicted) in &free {
            let near = grids[c].near(keypoints[c], *predicted);
            let mut dists: Vec<(f32, usize)> = near.iter().map(|&k| (distance(&descriptors[c], k, &descriptors[a], r[0]), k)).collect();
            dists.sort_by(|x, y| x.0.total_cmp(&y.0));
            let Some(&(first, k)) = dists.first() else { continue };
            let second = dists.get(1).map_or(f32::INFINITY, |d| d.0);
            if first <= limit && first < TRANSFER_RATIO * second {
                let mut ids = [0; 3];
                (ids[a], ids[b], ids[c]) = (r[0], r[1], k);
                triples.push(ids);
            }
        }
    }
    triples.sort_unstable();
    triples.dedup();
    // A keypoint completed twice (by two pairs' matches or two matches) is ambiguous: drop all.
    for v in 0..3 {
        let mut count: HashMap<usize, usize> = HashMap::new();
        for t in &triples {
            *count.entry(t[v]).or_default() += 1;
        }
        triples.retain(|t| count[&t[v]] == 1);
    }
    // Each pair of a triple must already have that match, or neither of its keypoints matched
    // in that pair (else the tracks would join two keypoints of one image).
    let given: [HashSet<[usize; 2]>; 3] = [0, 1, 2].map(|k| matches[k].iter().copied().collect());
    let fits = |t: &[usize; 3]| {
        PAIRS.iter().enumerate().all(|(k, &(i, j))| given[k].contains(&[t[i], t[j]]) || (!matched[i][j].contains(&t[i]) && !matched[j][i].contains(&t[j])))
    };
    triples.retain(fits);
    Ok([0, 1, 2].map(|k| {
        let (i, j) = PAIRS[k];
        triples.iter().map(|t| [t[i], t[j]]).filter(|m| !given[k].contains(m)).collect()
    }))
}
