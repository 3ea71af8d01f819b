//! Linking pairwise matches into tracks over the three views.
//!
//! A match is an index pair into the keypoint arrays of two images. Keypoints joined by
//! matches form connected components; a component with one keypoint in each of the three
//! images (joined by two or three matches) is a three-view point; a component of one match is a
//! point of that pair. A component holding two keypoints of the same image is inconsistent (the
//! matcher linked one keypoint to two others); it is dropped and counted, never merged.

use crate::error::{Error, Result};
use crate::views::PAIRS;

/// Where a point comes from: all three views, or one pair (index into [`PAIRS`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Source {
    ThreeView,
    Pair(usize),
}

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Tracks {
    /// Keypoint index per image, `None` where the point is not seen.
    pub keypoints: Vec<[Option<usize>; 3]>,
    pub source: Vec<Source>,
    /// Components dropped because they held two keypoints of one image.
    pub inconsistent: usize,
    /// Matches repeated verbatim (ignored).
    pub duplicates: usize,
}

fn find(parent: &mut [usize], mut a: usize) -> usize {
    while parent[a] != a {
        parent[a] = parent[parent[a]];
        a = parent[a];
    }
    a
}

/// Tracks from the keypoint counts of the three images and the matches of the pairs (0,1),
/// (0,2), (1,2).
pub fn link(n_keypoints: [usize; 3], matches: [&[[usize; 2]]; 3]) -> Result<Tracks> {
    let offset = [0, n_keypoints[0], n_keypoints[0] + n_keypoints[1]];
    let total = offset[2] + n_keypoints[2];
    let mut parent: Vec<usize> = (0..total).collect();
    let mut used = vec![false; total];
    let mut duplicates = 0;
    for (k, &(i, j)) in PAIRS.iter().enumerate() {
        if let Some((row, m)) = matches[k].iter().enumerate().find(|(_, m)| m[0] >= n_keypoints[i] || m[1] >= n_keypoints[j]) {
            return Err(Error::invalid(
                format!("matches{i}{j}"),
                format!("row {row} = {m:?} indexes past the {} and {} keypoints", n_keypoints[i], n_keypoints[j]),
            ));
        }
        // A repeated match joins nodes already joined, so only its count matters. Sorting
        // (not hashing) finds them: `link` runs once per candidate on every match.
        let mut sorted = matches[k].to_vec();
        sorted.sort_unstable();
        sorted.dedup();
        duplicates += matches[k].len() - sorted.len();
        for m in matches[k] {
            let (a, b) = (offset[i] + m[0], offset[j] + m[1]);
            used[a] = true;
            used[b] = true;
            let (ra, rb) = (find(&mut parent, a), find(&mut parent, b));
            if ra != rb {
                parent[ra] = rb;
            }
        }
    }
    // The members of each component, components in order of their root and members in node
    // order: (root, node) sorted.
    let mut by_root: Vec<(usize, usize)> = (0..total).filter(|&n| used[n]).map(|n| (find(&mut parent, n), n)).collect();
    by_root.sort_unstable();
    let image_of = |node: usize| if node < offset[1] { 0 } else if node < offset[2] { 1 } else { 2 };
    let mut out = Tracks { keypoints: Vec::new(), source: Vec::new(), inconsistent: 0, duplicates };
    for component in by_root.chunk_by(|x, y| x.0 == y.0) {
        let mut kp = [None; 3];
        let mut ok = true;
        for &(_, n) in component {
            let img = image_of(n);
            if kp[img].is_some() {
                ok = false;
                break;
            }
            kp[img] = Some(n - offset[img]);
        }
        if !ok {
            out.inconsistent += 1;
            continue;
        }
        let source = match kp {
            [Some(_), Some(_), Some(_)] => Source::ThreeView,
            [Some(_), Some(_), None] => Source::Pair(0),
            [Some(_), None, Some(_)] => Source::Pair(1),
            _ => Source::Pair(2),
        };
        out.keypoints.push(kp);
        out.source.push(source);
    }
    Ok(out)
}
