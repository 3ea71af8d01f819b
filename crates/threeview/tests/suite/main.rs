//! The integration tests, one binary: each module was its own test target, and linking thirteen
//! optimised binaries took longer than running them.

mod common;
mod distortion;
mod errors;
mod exact;
mod fundamental;
mod init;
mod motion;
mod paper_equations;
mod points;
mod properties;
mod ransac;
mod refine;
mod reliability;
mod scale;
mod simulate;
