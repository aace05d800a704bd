//! The closed loop: plant + actuator + controller + disturbances as one augmented ODE.
//! (stub: being written; the types below are the contract.)

use nalgebra::SVector;

/// Everything sampled at the start of one integration step (t_k, x_k), k = 0..=n_steps.
#[derive(Debug)]
pub struct Sample<'a, const N: usize> {
    /// Time (s).
    pub t: f64,
    /// True configuration.
    pub q: &'a [f64],
    /// True generalised velocity.
    pub v: SVector<f64, N>,
    /// Tracking error q ⊖ q_d (true, not measured).
    pub error: SVector<f64, N>,
    /// Velocity error v − v_d.
    pub error_rate: SVector<f64, N>,
    /// Commanded force before saturation (N·m / N).
    pub tau_cmd: SVector<f64, N>,
    /// Applied force after filter and saturation.
    pub tau_applied: SVector<f64, N>,
    /// Disturbance force in the generalised coordinates (N·m / N).
    pub disturbance: SVector<f64, N>,
    /// Coordinates whose applied force sits at the saturation limit.
    pub saturated: [bool; N],
    /// True unmatched disturbance φ1 (rad/s) in the kinematic channel.
    pub phi_true: SVector<f64, N>,
    /// Observer estimate φ̂, if the design has an observer.
    pub phi_hat: Option<SVector<f64, N>>,
    /// The plant's extra outputs ([`crate::model::Plant::outputs`]).
    pub outputs: &'a [f64],
    /// The same outputs evaluated at the reference configuration q_d.
    pub reference_outputs: &'a [f64],
    /// Total momentum where conserved (free-floating).
    pub momentum: Option<[f64; 6]>,
}

/// Something that watches every step of a run (metrics, time-history recorder).
pub trait StepObserver<const N: usize> {
    /// Called once per integration step and once at the end time.
    fn observe(&mut self, s: &Sample<N>);
}
