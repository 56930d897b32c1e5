//! The recording label of MS3L (§III): deviation of the navigation policy from the references and
//! the binary label ε the recording policy learns.

pub use ms3l_formats::sample::Action;

fn sq_dist(a: Action, b: Action) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)
}

/// Deviation weights and threshold.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviationParams {
    /// Weight of the human reference (the paper: γ = 0.8).
    pub gamma: f32,
    /// ε = [e > τ]. The paper prints 0.00025; the authors' code used 0.0025, later 0.0005.
    pub tau: f32,
}

impl DeviationParams {
    /// The paper's numbers: γ = 0.8, τ = 0.00025.
    pub const fn paper() -> Self {
        Self { gamma: 0.8, tau: 0.00025 }
    }
    /// The code has no mixing: one reference, the label the frame carries (the human's where there
    /// is one, else the sensor policy's), which is γ = 1 here; τ = 0.0005.
    pub const fn code() -> Self {
        Self { gamma: 1.0, tau: 0.0005 }
    }
}

/// e = γ‖π_n − π_h‖² + (1 − γ)‖π_n − π_s‖².
///
/// Without a human label (every self-supervised frame) the human term has nothing to measure, so
/// its weight moves to the sensor term: e = ‖π_n − π_s‖². Keeping (1 − γ) there would shrink every
/// self-supervised deviation by 5× with γ = 0.8 and silently raise the threshold; the authors'
/// code likewise compares against the one label a frame carries.
pub fn deviation(
    params: &DeviationParams,
    nav: Action,
    human: Option<Action>,
    sensor: Action,
) -> f32 {
    match human {
        Some(h) => params.gamma * sq_dist(nav, h) + (1.0 - params.gamma) * sq_dist(nav, sensor),
        None => sq_dist(nav, sensor),
    }
}

/// ε: 1 when the navigation policy deviates more than τ (the frame is worth recording).
pub fn epsilon(
    params: &DeviationParams,
    nav: Action,
    human: Option<Action>,
    sensor: Action,
) -> bool {
    deviation(params, nav, human, sensor) > params.tau
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deviation_weights_the_two_references() {
        let p = DeviationParams::paper();
        let e = deviation(&p, [0.5, 0.0], Some([0.5, 0.1]), [0.0, 0.0]);
        assert!((e - (0.8 * 0.01 + 0.2 * 0.25)).abs() < 1e-7, "{e}");
        assert_eq!(deviation(&p, [0.3, -0.2], Some([0.3, -0.2]), [0.3, -0.2]), 0.0);
    }

    #[test]
    fn without_a_human_label_the_sensor_term_takes_full_weight() {
        let p = DeviationParams::paper();
        let e = deviation(&p, [1.0, 0.0], None, [1.0, 0.1]);
        assert!((e - 0.01).abs() < 1e-7);
    }

    #[test]
    fn epsilon_thresholds_at_tau() {
        let p = DeviationParams { gamma: 0.8, tau: 0.25 };
        assert!(!epsilon(&p, [0.0, 0.0], None, [0.0, 0.5])); // e = 0.25 exactly: not above τ
        assert!(epsilon(&p, [0.0, 0.0], None, [0.0, 0.51]));
        assert_eq!(DeviationParams::code().tau, 0.0005);
        // The code preset measures against the frame's own label: the human's where it exists.
        let c = DeviationParams::code();
        assert_eq!(deviation(&c, [0.0, 0.0], Some([0.0, 0.1]), [0.0, 0.9]), 0.1f32 * 0.1);
        assert_eq!(deviation(&c, [0.0, 0.0], None, [0.0, 0.5]), 0.25);
    }
}
