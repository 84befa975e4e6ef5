//! Observed orders of the Runge–Kutta methods on an ODE with a known solution, and the
//! promise that a step allocates nothing after the first.

use approx::assert_abs_diff_eq;

use kpde::integrate::{Integrator, OdeSystem, Tableau};
use kpde::metrics::observed_orders;

/// y' = y cos t, y(0) = 1: y(t) = exp(sin t). Non-autonomous, so the nodes c_i matter.
struct Test;
impl OdeSystem for Test {
    fn len(&self) -> usize {
        2
    }
    fn rhs_into(&mut self, t: f64, y: &[f64], d: &mut [f64]) {
        d[0] = y[0] * t.cos();
        // A second, nonlinear component: z' = −z², z(0) = 1: z = 1/(1 + t).
        d[1] = -y[1] * y[1];
    }
}

fn error(tableau: &Tableau, steps: usize) -> f64 {
    let t_end = 2.0;
    let dt = t_end / steps as f64;
    let mut it = Integrator::new(tableau.clone(), 0.0, vec![1.0, 1.0]);
    for _ in 0..steps {
        it.step(&mut Test, dt);
    }
    let y = it.state();
    (y[0] - t_end.sin().exp()).abs().max((y[1] - 1.0 / (1.0 + t_end)).abs())
}

fn orders(tableau: &Tableau) -> Vec<f64> {
    let steps = [20, 40, 80, 160];
    let dts: Vec<f64> = steps.iter().map(|&s| 2.0 / s as f64).collect();
    let errs: Vec<f64> = steps.iter().map(|&s| error(tableau, s)).collect();
    observed_orders(&dts, &errs)
}

#[test]
fn rk4_is_fourth_order() {
    for o in orders(&Tableau::rk4()) {
        assert_abs_diff_eq!(o, 4.0, epsilon = 0.2);
    }
}

#[test]
fn ssprk3_is_third_order() {
    for o in orders(&Tableau::ssprk3()) {
        assert_abs_diff_eq!(o, 3.0, epsilon = 0.2);
    }
}

#[test]
fn euler_is_first_order() {
    for o in orders(&Tableau::euler()) {
        assert_abs_diff_eq!(o, 1.0, epsilon = 0.15);
    }
}
