//! What both searches return for a row (its own module, so that the byte search, a child of
//! the float one's module, does not import its parent).

/// One row's nearest column, its squared distance and the second smallest distance.
#[derive(Debug, Clone, Copy)]
pub(super) struct Nearest {
    pub(super) index: usize,
    pub(super) first: f32,
    pub(super) second: f32,
}
