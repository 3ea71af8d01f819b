//! Errors returned by every public entry point. No public function panics on user data.

use std::fmt;

/// Everything that can go wrong, each variant naming what a caller must fix or know.
#[derive(Debug, Clone, PartialEq)]
pub enum Error {
    /// An argument is malformed: wrong shape, non-finite, zero, out of range.
    InvalidInput { argument: String, problem: String },
    /// Too few point matches in a pair for a step that needs them.
    TooFewMatches { pair: (usize, usize), got: usize, needed: usize },
    /// The focal length of `camera` is not real: the minimiser of the paper's cost has
    /// x = (f0/f)^2 - 1 <= -1 (Eq. 6), or the cost only decreases towards x = -1 (f -> infinity).
    ImaginaryFocalLength { camera: usize, x: f64 },
    /// The geometry does not determine the requested quantity (e.g. an exactly fixating pair
    /// for the two-view formula, an undetermined sign, collinear camera centres).
    DegenerateConfiguration { reason: String },
    /// An iteration hit its bound without meeting its stopping rule.
    NotConverged { stage: &'static str, iterations: usize },
}

pub type Result<T> = std::result::Result<T, Error>;

impl Error {
    pub(crate) fn invalid(argument: impl Into<String>, problem: impl Into<String>) -> Self {
        Error::InvalidInput { argument: argument.into(), problem: problem.into() }
    }

    pub(crate) fn degenerate(reason: impl Into<String>) -> Self {
        Error::DegenerateConfiguration { reason: reason.into() }
    }
}

impl fmt::Display for Error {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Error::InvalidInput { argument, problem } => write!(f, "invalid {argument}: {problem}"),
            Error::TooFewMatches { pair, got, needed } => write!(
                f,
                "pair ({}, {}) has {got} point matches, at least {needed} are needed",
                pair.0, pair.1
            ),
            Error::ImaginaryFocalLength { camera, x } => {
                if x.is_finite() {
                    write!(
                        f,
                        "imaginary focal length for camera {camera}: (f0/f)^2 - 1 = {x:.6} <= -1 \
                         (the fundamental matrices are inconsistent with a real focal length)"
                    )
                } else {
                    write!(
                        f,
                        "imaginary focal length for camera {camera}: the cost has no minimum with \
                         a real focal length"
                    )
                }
            }
            Error::DegenerateConfiguration { reason } => write!(f, "degenerate configuration: {reason}"),
            Error::NotConverged { stage, iterations } => {
                write!(f, "{stage} did not converge in {iterations} iterations")
            }
        }
    }
}

impl std::error::Error for Error {}
