//! The Cauchy loss `s^2/2 ln(1 + r^2/s^2)` of the joint refinement's residuals (pixels), summed.

/// `sum s^2/2 ln(1 + r^2/s^2)` over the residuals `r` (the Cauchy cost). The logarithms are
/// taken of products of the factors, one `ln` per many residuals: one `ln_1p` per residual was a
/// fifth of a zoom-set triplet's initialisation. A factor `1 + x` drops x's bits below 2^-53, so
/// the sum moves by at most ~1e-16 per residual, far below the fits' 1e-6 stopping rule.
pub(crate) fn cost_sum(residuals: &[f64], scale: f64) -> f64 {
    const LANES: usize = 8;
    // Factors from LARGE_FACTOR up take `ln_1p` one by one, so that each lane's product grows by
    // less than LARGE_FACTOR per chunk and, flushed above FLUSH_PRODUCT, stays finite.
    const LARGE_FACTOR: f64 = 1e30;
    const FLUSH_PRODUCT: f64 = 1e270;
    let inverse = 1.0 / (scale * scale);
    let ln_1p_each = |r: &[f64]| r.iter().map(|&v| (v * v * inverse).ln_1p()).sum::<f64>();
    let mut logs = 0.0;
    let mut product = [1.0f64; LANES];
    let chunks = residuals.chunks_exact(LANES);
    let rest = chunks.remainder();
    for chunk in chunks {
        let factor: [f64; LANES] = std::array::from_fn(|l| 1.0 + chunk[l] * chunk[l] * inverse);
        // NaN fails the test too, and its ln_1p keeps it.
        if factor.iter().all(|&f| f < LARGE_FACTOR) {
            for (p, f) in product.iter_mut().zip(factor) {
                *p *= f;
            }
            if product.iter().any(|&p| p > FLUSH_PRODUCT) {
                logs += product.iter().map(|p| p.ln()).sum::<f64>();
                product = [1.0; LANES];
            }
        } else {
            logs += ln_1p_each(chunk);
        }
    }
    logs += product.iter().map(|p| p.ln()).sum::<f64>() + ln_1p_each(rest);
    0.5 * scale * scale * logs
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one_by_one(residuals: &[f64], scale: f64) -> f64 {
        residuals.iter().map(|&r| 0.5 * scale * scale * (r * r / (scale * scale)).ln_1p()).sum()
    }

    #[test]
    fn the_cauchy_cost_in_products_is_the_sum_of_its_terms() {
        // Inliers and outliers of every size (a deterministic spread), lengths around the chunks.
        let spread = |n: usize, big: f64| -> Vec<f64> {
            (0..n).map(|k| ((k as f64 * 0.754_877_666).fract() - 0.5) * if k % 7 == 3 { big } else { 3.0 }).collect()
        };
        for (n, big, scale) in [(0, 1.0, 1.0), (5, 1.0, 1.0), (8, 1e3, 1.0), (1001, 1e3, 1.0), (4096, 1e7, 0.5), (3000, 1e20, 2.0), (20_000, 4.0, 1.0)] {
            let r = spread(n, big);
            let (fast, plain) = (cost_sum(&r, scale), one_by_one(&r, scale));
            assert!((fast - plain).abs() <= 1e-13 * plain.max(1.0), "n {n}, outliers {big}: {fast} vs {plain}");
        }
        // A flush of a lane's product: residuals of 1e14 px are factors of 1e28, each lane passes
        // 1e270 within ten chunks.
        let r = vec![1e14; 8 * 40 + 3];
        assert!((cost_sum(&r, 1.0) / one_by_one(&r, 1.0) - 1.0).abs() < 1e-14);
        // An infinite residual (Sampson error of a degenerate F) is an infinite cost, NaN stays NaN.
        let mut r = spread(100, 10.0);
        r[41] = f64::INFINITY;
        assert_eq!(cost_sum(&r, 1.0), f64::INFINITY);
        r[41] = f64::NAN;
        assert!(cost_sum(&r, 1.0).is_nan());
    }
}
