//! One function compiled for several x86-64 instruction sets and chosen at run time.
//!
//! The hot sums (`refine::track_term`, `refine::pair_term`) are written on plain arrays that
//! the compiler vectorises; compiled with AVX-512 or AVX2 enabled they run on wider registers.
//! The copies run the same IEEE operations in the same order (no fast-math, no reassociation),
//! so they return the same bits: only the instructions differ, and the tests check it.

/// An instruction set a variant is compiled for, widest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Width {
    Avx512,
    Avx2,
    Baseline,
}

impl Width {
    /// Whether this CPU runs the variant.
    pub(crate) fn runs_here(self) -> bool {
        match self {
            #[cfg(target_arch = "x86_64")]
            Width::Avx512 => is_x86_feature_detected!("avx512f"),
            #[cfg(target_arch = "x86_64")]
            Width::Avx2 => is_x86_feature_detected!("avx2"),
            #[cfg(not(target_arch = "x86_64"))]
            Width::Avx512 | Width::Avx2 => false,
            Width::Baseline => true,
        }
    }

    /// The widest variant this CPU runs (the feature test is cached by `std`).
    pub(crate) fn best() -> Width {
        Width::all().into_iter().find(|w| w.runs_here()).unwrap_or(Width::Baseline)
    }

    /// Every width, widest first (the tests compare the ones that run here).
    pub(crate) fn all() -> [Width; 3] {
        [Width::Avx512, Width::Avx2, Width::Baseline]
    }
}

/// `wide_variants! { $(#[doc])* pub(crate) fn name / name_at(args) -> T = body; }` defines
/// `name(args)`, which runs `body` compiled for the widest instruction set of this CPU, and
/// `name_at(width, args)`, which runs the given width's copy (the baseline when the CPU lacks
/// it). `body` must be `#[inline(always)]`, so that each copy is compiled with its features.
macro_rules! wide_variants {
    ($(#[$meta:meta])* $vis:vis fn $name:ident / $at:ident($($arg:ident: $ty:ty),* $(,)?) -> $ret:ty = $body:ident;) => {
        $(#[$meta])*
        $vis fn $name($($arg: $ty),*) -> $ret {
            $at($crate::simd::Width::best(), $($arg),*)
        }

        /// The copy compiled for `width` (the baseline's when this CPU does not run it).
        $vis fn $at(width: $crate::simd::Width, $($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            {
                #[target_feature(enable = "avx512f")]
                unsafe fn avx512($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                #[target_feature(enable = "avx2")]
                unsafe fn avx2($($arg: $ty),*) -> $ret {
                    $body($($arg),*)
                }
                if width.runs_here() {
                    match width {
                        // SAFETY: this CPU has the instructions the copy is compiled for.
                        $crate::simd::Width::Avx512 => return unsafe { avx512($($arg),*) },
                        // SAFETY: as above.
                        $crate::simd::Width::Avx2 => return unsafe { avx2($($arg),*) },
                        $crate::simd::Width::Baseline => {}
                    }
                }
            }
            #[cfg(not(target_arch = "x86_64"))]
            let _ = width;
            $body($($arg),*)
        }
    };
}

pub(crate) use wide_variants;
