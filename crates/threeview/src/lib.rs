//! threeview: initialising 3-D reconstruction from three uncalibrated views.
//!
//! Implements Y. Kanazawa, Y. Sugaya, K. Kanatani, "Decomposing Three Fundamental Matrices for
//! Initializing 3-D Reconstruction from Three Views", IPSJ TCVA 6 (2014). One module per stage
//! of the paper:
//!
//! - [`focal`]: focal lengths from the three fundamental matrices (Sec. 3, Eqs. 3-8)
//! - [`twoview`]: the two-view baseline (Bougnoux's formula) and per-pair motion
//! - [`motion`]: translations and rotations, sign selection (Secs. 4-7, Eqs. 9-20)
//! - [`fundamental`]: fundamental matrices from inlier matches (8-point, EFNS maximum likelihood)
//! - [`sampson`]: the Sampson error of a match and its gradient in F, the one definition
//! - [`ransac`]: robust F: LO-RANSAC with DEGENSAC and the real-focal check
//! - [`distortion`]: radial lens distortion (a division model) from the pairs, before the decomposition
//! - [`correction`]: optimal correction of matched points (Sec. 8, Eqs. 21-24, corrected)
//! - [`triangulation`]: 3-D points and the mirror test (Sec. 9, Eqs. 25-28)
//! - [`tracks`], [`points`]: pairwise matches -> tracks -> reconstructed points
//! - [`scale`]: the baselines' relative scale from three-view tracks (robust initialiser)
//! - [`refine`]: the three cameras refined jointly on the pairwise matches and tracks (robust initialiser)
//! - [`views`]: the vocabulary every stage shares: pairs, matches, cameras
//! - [`frame`]: OpenCV pixel convention <-> the paper's frame (Eq. 1)
//! - [`three_view`]: the public entry points in pixels
//! - [`matching`]: exact mutual nearest-neighbour descriptor matching with the ratio test
//! - [`init`]: the robust initialiser of real images' matches (candidates, joint refinement, verdict)
//! - [`reliability`]: degeneracy diagnostics and the reasons a result is not reliable
//! - [`simulate`]: synthetic scenes with known truth, the paper's scene (Sec. 10, Fig. 7)
//! - [`monte_carlo`]: the paper's experiment (Sec. 10, Eq. 29)
//!
//! Misprints of the paper and their corrections are listed in `docs/errata.md`.
//!
//! No library code panics on user data (`docs/reliability.md`): unwrap, expect and panic are
//! denied outside tests, and the Python binding still catches any panic as an InternalError.
#![cfg_attr(not(test), deny(clippy::unwrap_used, clippy::expect_used, clippy::panic))]
// `!(x > 0.0)` is deliberate throughout: unlike `x <= 0.0` it is also true for NaN.
#![allow(clippy::neg_cmp_op_on_partial_ord)]

pub mod correction;
pub mod distortion;
pub mod error;
pub mod focal;
pub mod frame;
pub mod fundamental;
pub mod geometry;
pub mod init;
mod lm;
pub mod matching;
pub mod monte_carlo;
pub mod motion;
pub mod points;
pub mod ransac;
pub mod refine;
pub mod reliability;
pub mod sampson;
pub mod scale;
pub mod simulate;
mod simd;
pub mod three_view;
pub mod tracks;
pub mod triangulation;
pub mod twoview;
pub mod views;

pub use error::{Error, Result};
pub use motion::SignRule;
pub use reliability::{Diagnostics, PairDiagnostics, Warning};
pub use three_view::{
    decompose, relative_pose, two_view, two_view_focal_lengths, FocalMode, ImageGeometry, Options, ThreeViewCameras, TwoViewCameras,
};
pub use views::{Camera, PairMatches, PairPixels, PAIRS};
