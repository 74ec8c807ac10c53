//! The observability index of eq. (6), det J = (psi' + wL) / rho, evaluated in
//! the model form of docs/method.md §4 so that no noisy bearing is differentiated:
//! psi' + wL = (-vF sin g + d wF cos g + vL sin psi) / rho.

use formation_wire::geometry::{Polar, Twist};

use crate::model::{self};

/// det J at state `s` under the follower velocity `uf` and leader velocity `ul`.
/// `rho_min` keeps a near-zero distance estimate from blowing the index up.
pub fn det_j(s: &Polar, uf: Twist, ul: Twist, d: f64, rho_min: f64) -> f64 {
    let rho = s.rho.max(rho_min);
    model::bearing_rate_numerator(&model::to_state(s), uf, ul, d) / (rho * rho)
}

/// The index the nominal (desired) motion would give: |wL + psi_des'| / rho_hat.
/// It depends only on the plan, not on the active law's own oscillation.
pub fn nominal_index(rho_hat: f64, ul: Twist, psi_des_rate: f64, rho_min: f64) -> f64 {
    (ul.w + psi_des_rate).abs() / rho_hat.max(rho_min)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::{derivative, to_state};

    #[test]
    fn model_form_equals_definition() {
        let s = Polar::new(0.35, 2.2, 0.9);
        let (uf, ul) = (Twist::new(0.4, -0.7), Twist::new(0.3, 0.39));
        let psi_dot = derivative(&to_state(&s), uf, ul, 0.1)[1];
        let expected = (psi_dot + ul.w) / s.rho;
        assert!((det_j(&s, uf, ul, 0.1, 0.05) - expected).abs() < 1e-12);
    }

    #[test]
    fn straight_formation_motion_is_unobservable() {
        // Follower moving in parallel with the leader at the same speed: psi' = 0, wL = 0.
        let s = Polar::new(0.3, 2.356, 0.0);
        let ul = Twist::new(0.3, 0.0);
        // With beta = 0 and the same velocity, the bearing does not change.
        assert!(det_j(&s, ul, ul, 0.1, 0.05).abs() < 1e-12);
        assert_eq!(nominal_index(0.3, ul, 0.0, 0.05), 0.0);
        assert!((nominal_index(0.3, Twist::new(0.3, 0.3), 0.0, 0.05) - 1.0).abs() < 1e-12);
    }
}
