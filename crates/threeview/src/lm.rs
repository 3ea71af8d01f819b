//! The one Levenberg-Marquardt loop of the crate, after PoseLib's `lm_impl.h`: a [`Problem`]
//! supplies its cost, its normal equations `(J^T W J, J^T W r)` and the update of its parameters
//! by a step; the loop owns the damping, the acceptance of a step and the iteration count, and
//! asks the problem whether an accepted step ends the fit.
//!
//! Its users differ in how they damp and accept ([`Method`] carries that): the joint refinement
//! and the fallback fit of F damp the diagonal by a factor that falls after an accepted step
//! and rises after a rejected one and accept a step only if it lowers the cost (each with its
//! own damping rule and schedule); the scale fit takes Gauss-Newton steps with a fixed small
//! damping and no cost at all.

use nalgebra::allocator::Allocator;
use nalgebra::{Cholesky, DefaultAllocator, Dim, OMatrix, OVector};

/// What the loop fits. `D` is the dimension of the parameter steps.
pub(crate) trait Problem<D: Dim>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    type Params: Clone;

    /// The cost at `params`; a step to a point whose cost is not finite is rejected. Only
    /// [`Method::Marquardt`] calls it: a Gauss-Newton problem needs none.
    fn cost(&self, _params: &Self::Params) -> f64 {
        f64::NAN
    }

    /// `(J^T W J, J^T W r)` at `params`: the step solves `(H + damping) delta = -g`.
    fn normal_equations(&self, params: &Self::Params) -> (OMatrix<f64, D, D>, OVector<f64, D>);

    /// The parameters moved by `delta`.
    fn step(&self, params: &Self::Params, delta: &OVector<f64, D>) -> Self::Params;

    /// Whether the fit stops after the accepted `step`.
    fn converged(&self, step: &Accepted<'_, Self::Params, D>) -> bool;
}

/// An accepted step, as [`Problem::converged`] sees it.
pub(crate) struct Accepted<'a, P, D: Dim>
where
    DefaultAllocator: Allocator<D>,
{
    /// The costs before and after it (`None` with [`Method::GaussNewton`], which evaluates none).
    pub costs: Option<(f64, f64)>,
    pub delta: &'a OVector<f64, D>,
    /// The parameters after it.
    pub params: &'a P,
}

/// How the steps are damped and taken.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Method {
    /// Levenberg-Marquardt: a step is taken if its cost is finite and lower than the current
    /// one; else the damping factor rises and the step is solved again.
    Marquardt { damping: Damping, schedule: Schedule },
    /// Gauss-Newton: every step with finite entries is taken, damped by `H + fraction max_k(H_kk) I`;
    /// the fit stops at one that is not finite or a system that does not factorise. No cost is
    /// evaluated.
    GaussNewton { fraction: f64 },
}

/// Marquardt's damping of the diagonal by the factor `lambda`.
#[derive(Debug, Clone, Copy)]
pub(crate) enum Damping {
    /// `H_kk + lambda max(H_kk, floor)`.
    Scaled { floor: f64 },
    /// `H_kk (1 + lambda) + epsilon`.
    Multiplied { epsilon: f64 },
}

/// How Marquardt's `lambda` moves.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Schedule {
    pub initial: f64,
    /// After a taken step, `lambda = max(lambda * decrease, min)`.
    pub decrease: f64,
    pub min: f64,
    /// After a rejected step or a failed factorisation, `lambda *= increase`.
    pub increase: f64,
    /// An iteration gives up (no step lowers the cost) once `lambda` reaches `max` ...
    pub max: f64,
    /// ... or after this many tries.
    pub max_tries: usize,
}

/// The loop's constants.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Options {
    pub max_iterations: usize,
    pub method: Method,
}

/// The fitted parameters and how the fit ended.
#[derive(Debug, Clone)]
pub(crate) struct Fit<P> {
    pub params: P,
    /// Iterations run (each computes the normal equations once).
    pub iterations: usize,
    /// Whether it stopped before `max_iterations`: by [`Problem::converged`], or because no
    /// step was taken (a minimum to within rounding, or a singular system).
    pub converged: bool,
}

/// Levenberg-Marquardt (or Gauss-Newton) from `start`.
pub(crate) fn minimise<D: Dim, P: Problem<D>>(problem: &P, start: P::Params, opts: &Options) -> Fit<P::Params>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    // Gauss-Newton is one try per iteration with a damping that does not move.
    let schedule = match opts.method {
        Method::Marquardt { schedule, .. } => schedule,
        Method::GaussNewton { .. } => Schedule { initial: 0.0, decrease: 1.0, min: 0.0, increase: 1.0, max: f64::INFINITY, max_tries: 1 },
    };
    let marquardt = matches!(opts.method, Method::Marquardt { .. });
    let mut params = start;
    let mut cost = if marquardt { problem.cost(&params) } else { f64::NAN };
    let mut lambda = schedule.initial;
    for iteration in 0..opts.max_iterations {
        let (h, g) = problem.normal_equations(&params);
        let mut taken = None;
        let mut tries = 0;
        while tries < schedule.max_tries && lambda < schedule.max {
            tries += 1;
            let Some(chol) = Cholesky::new(damped(&h, lambda, &opts.method)) else {
                lambda *= schedule.increase;
                continue;
            };
            let delta = -chol.solve(&g);
            let trial = problem.step(&params, &delta);
            if marquardt {
                let trial_cost = problem.cost(&trial);
                if trial_cost.is_finite() && trial_cost < cost {
                    taken = Some((trial, delta, Some((cost, trial_cost))));
                    break;
                }
            } else if delta.iter().all(|v| v.is_finite()) {
                taken = Some((trial, delta, None));
                break;
            }
            lambda *= schedule.increase;
        }
        let Some((trial, delta, costs)) = taken else {
            return Fit { params, iterations: iteration + 1, converged: true };
        };
        params = trial;
        if let Some((_, new)) = costs {
            cost = new;
        }
        lambda = (lambda * schedule.decrease).max(schedule.min);
        if problem.converged(&Accepted { costs, delta: &delta, params: &params }) {
            return Fit { params, iterations: iteration + 1, converged: true };
        }
    }
    Fit { params, iterations: opts.max_iterations, converged: false }
}

/// The damped normal matrix, each rule in its own floating-point operations.
fn damped<D: Dim>(h: &OMatrix<f64, D, D>, lambda: f64, method: &Method) -> OMatrix<f64, D, D>
where
    DefaultAllocator: Allocator<D, D> + Allocator<D>,
{
    let mut out = h.clone();
    match *method {
        Method::Marquardt { damping: Damping::Scaled { floor }, .. } => {
            for k in 0..h.nrows() {
                out[(k, k)] += lambda * h[(k, k)].max(floor);
            }
        }
        Method::Marquardt { damping: Damping::Multiplied { epsilon }, .. } => {
            for k in 0..h.nrows() {
                out[(k, k)] *= 1.0 + lambda;
                out[(k, k)] += epsilon;
            }
        }
        Method::GaussNewton { fraction } => {
            let (rows, columns) = h.shape_generic();
            out += OMatrix::<f64, D, D>::identity_generic(rows, columns) * (fraction * h.diagonal().max());
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Matrix2, Vector2, U2};

    /// Rosenbrock's valley as least squares: r = (10 (y - x^2), 1 - x).
    struct Rosenbrock;

    impl Rosenbrock {
        fn residuals(p: &Vector2<f64>) -> Vector2<f64> {
            Vector2::new(10.0 * (p.y - p.x * p.x), 1.0 - p.x)
        }
    }

    impl Problem<U2> for Rosenbrock {
        type Params = Vector2<f64>;
        fn cost(&self, p: &Vector2<f64>) -> f64 {
            Self::residuals(p).norm_squared()
        }
        fn normal_equations(&self, p: &Vector2<f64>) -> (Matrix2<f64>, Vector2<f64>) {
            let j = Matrix2::new(-20.0 * p.x, 10.0, -1.0, 0.0);
            (j.transpose() * j, j.transpose() * Self::residuals(p))
        }
        fn step(&self, p: &Vector2<f64>, delta: &Vector2<f64>) -> Vector2<f64> {
            p + delta
        }
        fn converged(&self, step: &Accepted<'_, Vector2<f64>, U2>) -> bool {
            step.delta.norm() < 1e-12
        }
    }

    fn marquardt(damping: Damping) -> Method {
        Method::Marquardt { damping, schedule: Schedule { initial: 1e-3, decrease: 0.1, min: 1e-12, increase: 10.0, max: 1e12, max_tries: 50 } }
    }

    fn options(method: Method) -> Options {
        Options { max_iterations: 200, method }
    }

    #[test]
    fn every_damping_reaches_the_minimum_of_rosenbrocks_valley() {
        for method in [
            marquardt(Damping::Scaled { floor: 1e-12 }),
            marquardt(Damping::Multiplied { epsilon: 1e-15 }),
            Method::GaussNewton { fraction: 1e-9 },
        ] {
            let fit = minimise(&Rosenbrock, Vector2::new(-1.2, 1.0), &options(method));
            assert!(fit.converged && (fit.params - Vector2::new(1.0, 1.0)).norm() < 1e-9, "{method:?}: {fit:?}");
            assert!(fit.iterations > 2, "{method:?}: a valley takes more than a step or two");
        }
    }

    #[test]
    fn lower_cost_steps_never_raise_the_cost_and_the_budget_ends_a_fit_unconverged() {
        let mut opts = options(marquardt(Damping::Scaled { floor: 1e-12 }));
        let mut previous = f64::INFINITY;
        for budget in 1..6 {
            opts.max_iterations = budget;
            let fit = minimise(&Rosenbrock, Vector2::new(-1.2, 1.0), &opts);
            assert!(!fit.converged && fit.iterations == budget);
            let cost = Rosenbrock.cost(&fit.params);
            assert!(cost < previous && cost < Rosenbrock.cost(&Vector2::new(-1.2, 1.0)), "budget {budget}: {cost} after {previous}");
            previous = cost;
        }
    }

    #[test]
    fn a_singular_system_stops_the_fit_where_it_started() {
        struct Flat;
        impl Problem<U2> for Flat {
            type Params = Vector2<f64>;
            fn cost(&self, _: &Vector2<f64>) -> f64 {
                1.0
            }
            fn normal_equations(&self, _: &Vector2<f64>) -> (Matrix2<f64>, Vector2<f64>) {
                (Matrix2::zeros(), Vector2::new(1.0, 0.0))
            }
            fn step(&self, p: &Vector2<f64>, delta: &Vector2<f64>) -> Vector2<f64> {
                p + delta
            }
            fn converged(&self, _: &Accepted<'_, Vector2<f64>, U2>) -> bool {
                false
            }
        }
        let start = Vector2::new(0.5, -0.5);
        let fit = minimise(&Flat, start, &options(Method::GaussNewton { fraction: 1e-9 }));
        assert!(fit.converged && fit.iterations == 1 && fit.params == start, "{fit:?}");
    }
}
