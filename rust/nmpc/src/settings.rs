//! All NMPC options in one serde-able struct, with the seed's preset ([`NmpcSettings::paper`]) and
//! the project's tuned preset ([`NmpcSettings::tuned`]).
//!
//! Every default lives in exactly one place: the `Default` impls below (which are the paper
//! preset). The doc line of each field states meaning, unit and default.

use quadnmpc_plant::{AttitudeRef, Integrator, NU, NX};
use serde::{Deserialize, Serialize};

use crate::error::{NmpcError, Result};

/// What the input cost `‖U − U_ref‖²_R` is measured against.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputCostRef {
    /// `U_ref = 0`: the seed's cost on the absolute squared rotor speeds.
    #[default]
    Zero,
    /// `U_ref = m·g/(4α)` on every rotor: the cost penalises deviation from hover thrust.
    Hover,
    /// `U_ref(k)` = the differential-flatness feed-forward of the reference at `t + (k + ½)T`,
    /// including the disturbance estimate (see [`crate::flat`]); with explicit state/position
    /// windows, the input that holds still against the estimated wrench.
    Feedforward,
}

/// Solve mode of the SQP.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SqpMode {
    /// Iterate until the KKT or step tolerance is met or `max_sqp_iterations` is reached.
    #[default]
    Full,
    /// Real-time iteration: exactly one QP per control step (full step, no line search).
    Rti,
}

/// Hessian of the QP of each SQP iteration.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HessianApprox {
    /// Gauss–Newton: the (constant, diagonal) cost Hessian only; constraint curvature ignored.
    GaussNewton,
    /// Exact Lagrangian Hessian: the cost Hessian plus `−Σ λ_kᵀ ∇²f(X_k, U_k)` of the dynamics
    /// (forward differences of the analytic vector–Jacobian products, multipliers from the
    /// previous QP), each stage block convexified by eigenvalue clipping so that the QP stays
    /// convex. A solve falls back to Gauss–Newton once the KKT residual contracts by less than
    /// 1/2 per iteration (from the third iteration on).
    #[default]
    Exact,
}

/// Longest horizon for which the QP is condensed ([`QpSettings::condensing`],
/// [`QpSettings::unconstrained_shortcut`]): the condensed QP stores `N(N+1)/2` sensitivity
/// blocks and a dense `4N × 4N` Hessian.
pub const MAX_CONDENSED_HORIZON: usize = 100;

/// The linear algebra of the shortcut ([`QpSettings::unconstrained_shortcut`]): both give the
/// same QP solution (to rounding) from the same working-set rounds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ShortcutSolver {
    /// The Riccati recursion from [`RICCATI_MIN_HORIZON`] stages on, the condensed Hessian
    /// below (measured in `rust/nmpc/ABLATION.md`).
    #[default]
    Auto,
    /// Dense Cholesky solves of the condensed Hessian ([`crate::condense`]); no shortcut above
    /// [`MAX_CONDENSED_HORIZON`] stages.
    Condensed,
    /// A Riccati recursion on the multiple-shooting stages, `O(N)` per working-set round.
    Riccati,
}

impl ShortcutSolver {
    /// Whether the shortcut of a controller with horizon `n` runs the Riccati recursion.
    pub fn riccati(self, n: usize) -> bool {
        match self {
            Self::Auto => n >= RICCATI_MIN_HORIZON,
            Self::Condensed => false,
            Self::Riccati => true,
        }
    }
}

/// Shortest horizon at which [`ShortcutSolver::Auto`] takes the Riccati recursion.
pub const RICCATI_MIN_HORIZON: usize = 1;

/// Largest [`NmpcSettings::max_sqp_iterations`] accepted by [`NmpcSettings::validate`].
pub const MAX_SQP_ITERATIONS: u32 = 1000;

/// Largest [`QpSettings::max_iter`] accepted by [`NmpcSettings::validate`].
pub const MAX_QP_ITERATIONS: u32 = 1000;

/// Smallest KKT and QP tolerance accepted by [`NmpcSettings::validate`] (relative tolerances
/// below it are not met in double precision on this problem's scaling).
pub const MIN_TOLERANCE: f64 = 1e-12;

/// Smallest [`NmpcSettings::tol_step`] accepted by [`NmpcSettings::validate`].
pub const MIN_STEP_TOLERANCE: f64 = 1e-14;

/// Options of the QP solves: Clarabel's settings and the condensed shortcut.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct QpSettings {
    /// Maximum interior-point iterations per QP, at most [`MAX_QP_ITERATIONS`] [-]. Default 50.
    pub max_iter: u32,
    /// Absolute duality-gap tolerance, in [1e-12, 1] [cost units]. Default 1e-6.
    pub tol_gap_abs: f64,
    /// Relative duality-gap tolerance, in [1e-12, 1] [-]. Default 1e-6.
    pub tol_gap_rel: f64,
    /// Primal/dual feasibility tolerance, in [1e-12, 1] [-]. Default 1e-6.
    pub tol_feas: f64,
    /// Ruiz equilibration of the QP data (computed once, at solver setup) [-]. Default true.
    pub equilibrate: bool,
    /// Iterative refinement of each KKT solve [-]. Default false (measured: no accuracy loss).
    pub iterative_refinement: bool,
    /// Keep one Clarabel solver and overwrite its data (`update_A/q/b`) instead of rebuilding it
    /// for every QP [-]. Default true.
    pub reuse_solver: bool,
    /// Give Clarabel the condensed QP ([`crate::condense`]: states eliminated, dense in the
    /// inputs and slacks) instead of the sparse multiple-shooting QP [-]. Same solution; default
    /// false (measured in `rust/nmpc/ABLATION.md`: the condensed QP needs about twice the
    /// interior-point iterations at the same cost per iteration). At most
    /// [`MAX_CONDENSED_HORIZON`] stages.
    pub condensing: bool,
    /// First solve the condensed QP by dense Cholesky solves with the slacks at zero and a
    /// working set of input bounds held as equalities, and call Clarabel only if that does not
    /// reach a point that satisfies every row with non-negative multipliers — such a point is
    /// the QP's exact optimum ([`crate::condense`]) [-]. Default true (measured in
    /// `rust/nmpc/ABLATION.md`: 3–13× faster per step; on the seed's tasks almost no QP has an
    /// active bound). Its linear algebra is [`Self::shortcut_solver`]; the Riccati recursion's
    /// working set also holds the other inequality rows (obstacle and soft-constraint rows,
    /// their slacks at zero or free), starting from those of Clarabel's last solution
    /// ([`crate::riccati`]).
    pub unconstrained_shortcut: bool,
    /// How the shortcut solves its equality-constrained QPs [-]: on the condensed `4N × 4N`
    /// Hessian (`O(N³)`, at most [`MAX_CONDENSED_HORIZON`] stages) or by a Riccati recursion on
    /// the stage structure (`O(N)`). Default [`ShortcutSolver::Auto`].
    pub shortcut_solver: ShortcutSolver,
    /// Testing hook: the QP of this SQP iteration (0-based, counted in every solve) fails
    /// without being solved, as a Clarabel failure would (status
    /// [`crate::QpStatus::Injected`]) [-]. Default None (off).
    pub fail_at_iteration: Option<u32>,
}

impl Default for QpSettings {
    fn default() -> Self {
        Self {
            max_iter: 50,
            tol_gap_abs: 1e-6,
            tol_gap_rel: 1e-6,
            tol_feas: 1e-6,
            equilibrate: true,
            iterative_refinement: false,
            reuse_solver: true,
            condensing: false,
            unconstrained_shortcut: true,
            shortcut_solver: ShortcutSolver::Auto,
            fail_at_iteration: None,
        }
    }
}

/// Offset-free tracking: a disturbance observer estimating a constant external wrench from the
/// one-step prediction error of the previously applied input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct EstimatorSettings {
    /// Estimate a constant external force and feed it to the prediction model [-]. Default false.
    pub enabled: bool,
    /// Also estimate a constant body torque [-]. Default false.
    pub estimate_torque: bool,
    /// Observer gain in (0, 1]: fraction of the one-step innovation added per step (1 = deadbeat)
    /// [-]. Default 0.7.
    pub gain: f64,
    /// Saturation of each force component of the estimate [N]. Default 50.
    pub max_force: f64,
    /// Saturation of each torque component of the estimate [N·m]. Default 10.
    pub max_torque: f64,
    /// Also estimate four input-gain factors (thrust/mass, roll, pitch and yaw moment over
    /// inertia, nominal 1) jointly with the wrench by a Kalman filter, and predict with the
    /// parameters they imply (mass and inertias divided by the factors), so that a plant whose
    /// mass, inertias or rotor coefficients differ from the model is not described by a wrench
    /// that follows the input [-]. The wrench's process noise is then the one whose steady-state
    /// Kalman gain is `gain`. Default false (see `rust/nmpc/ABLATION.md`, "Model mismatch").
    pub estimate_input_gains: bool,
    /// Random-walk standard deviation of each input-gain factor per update [-/step]. Default 0.01.
    pub input_gain_step_std: f64,
    /// The input-gain factors are kept in `[1/input_gain_max, input_gain_max]` [-]. Default 2.
    pub input_gain_max: f64,
}

impl Default for EstimatorSettings {
    fn default() -> Self {
        Self {
            enabled: false,
            estimate_torque: false,
            gain: 0.7,
            max_force: 50.0,
            max_torque: 10.0,
            estimate_input_gains: false,
            input_gain_step_std: 0.01,
            input_gain_max: 2.0,
        }
    }
}

impl EstimatorSettings {
    /// Check every field (the estimator part of [`NmpcSettings::validate`]); returns the first
    /// violation.
    ///
    /// ```
    /// use quadnmpc_nmpc::EstimatorSettings;
    /// assert!(EstimatorSettings::default().validate().is_ok());
    /// assert!(EstimatorSettings { gain: 0.0, ..Default::default() }.validate().is_err());
    /// ```
    pub fn validate(&self) -> Result<()> {
        fn bad(name: &'static str, value: f64, reason: &'static str) -> Result<()> {
            Err(NmpcError::InvalidSetting {
                name,
                value,
                reason,
            })
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if !(self.gain > 0.0 && self.gain <= 1.0) {
            return bad("estimator.gain", self.gain, "must be in (0, 1]");
        }
        if !nonneg(self.max_force) {
            return bad(
                "estimator.max_force",
                self.max_force,
                "must be finite and >= 0",
            );
        }
        if !nonneg(self.max_torque) {
            return bad(
                "estimator.max_torque",
                self.max_torque,
                "must be finite and >= 0",
            );
        }
        if !pos(self.input_gain_step_std) {
            return bad(
                "estimator.input_gain_step_std",
                self.input_gain_step_std,
                "must be finite and > 0",
            );
        }
        if !(self.input_gain_max.is_finite() && self.input_gain_max > 1.0) {
            return bad(
                "estimator.input_gain_max",
                self.input_gain_max,
                "must be finite and > 1",
            );
        }
        Ok(())
    }
}

/// Peak-aware weights: for `hold` seconds after the force estimate moves by more than
/// `trigger_force` in one update, the OCP uses these weights instead of the settings' `q_diag`,
/// `r_diag` and `terminal_scale` (a heavier position weight and a lighter input weight bring the
/// vehicle back faster after a disturbance step; on a steady flight the estimate moves slowly
/// and they never switch on). Inert without [`EstimatorSettings::enabled`] (only the
/// estimator's updates can trigger them). While they are on, warm-started QPs have no input
/// trust region ([`NmpcSettings::qp_input_step_max`]). Measured in `rust/nmpc/ABLATION.md`,
/// "Disturbance estimation and the 5 N step".
///
/// ```
/// use quadnmpc_nmpc::{NmpcSettings, TransientWeights};
/// let mut s = NmpcSettings::tuned();
/// s.transient = Some(TransientWeights { hold: 1.0, ..TransientWeights::default() });
/// assert!(s.validate().is_ok());
/// s.transient = Some(TransientWeights { trigger_force: 0.0, ..TransientWeights::default() });
/// assert!(s.validate().is_err());
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TransientWeights {
    /// Change of the force estimate between two consecutive updates (Euclidean norm) that
    /// switches the weights on [N]. Default 2.5: a force step F first moves the estimate by
    /// `gain`·F (3.5 N for the seed's 5 N at gain 0.7), while state noise σ = 2 cm/s, 0.02 rad/s
    /// moves it by ≈ 0.7 N per update (measured on the figure-8: with 1 N the weights were on in
    /// 97 % of the samples, with 2 N in 14 %, with 2.5 N in 1.3 %).
    pub trigger_force: f64,
    /// How long the weights stay on after the last trigger [s]. Default 2.5 (with 2 s the
    /// switch back to the preset's weights fell inside the deadline's recovery on some
    /// mismatched plants and left an overshoot above 0.03 m).
    pub hold: f64,
    /// Estimator updates after a reset whose jumps do not trigger [-]: the estimate starts at
    /// zero, so its first updates are its convergence to a wrench present from the start (wind),
    /// not a step (with gain 0.7 the k-th update moves it by 0.7·0.3^(k−1) of that wrench).
    /// Default 3.
    pub ignore_first_updates: u32,
    /// State weight diagonal while on, units as [`NmpcSettings::q_diag`]. Default the tuned
    /// preset's with position weights 400.
    pub q_diag: [f64; NX],
    /// Multiplier of `q_diag` at the last stage while on [-]. Default 10.
    pub terminal_scale: f64,
    /// Input weight diagonal while on, units as [`NmpcSettings::r_diag`]. Default `[0.01; 4]`
    /// (0.005 gave the same step peak and recovery, but with state noise a worst peak of 0.54
    /// instead of 0.46 m: its SQP solves after the switch converged less often).
    pub r_diag: [f64; NU],
    /// Recovery deadline after a confirmed trigger [s], or None (off). A trigger is confirmed
    /// when, at the next estimator update, the force estimate is still more than
    /// `trigger_force` past its value before the jump, measured along the jump (a step stays
    /// there; a spike in the measurement swings the estimate back past where it was). From
    /// then until `hold` s after that trigger, the predicted states at or after
    /// `deadline` s from it are weighed with `deadline_q_diag`: a soft "be back by then", the
    /// quadratic stand-in of the recovery constraint of `benchmarks/disturbance_bound.md`.
    /// Default 1.4: with the trigger one sample after a step, the deadline is 1.5 s after it
    /// (1.2–1.3 s asks too much of a lighter vehicle and it overshoots: measured in
    /// `rust/nmpc/ABLATION.md`, "Disturbance estimation and the 5 N step").
    pub deadline: Option<f64>,
    /// State weight diagonal of the predicted states at or after the deadline, units as
    /// [`NmpcSettings::q_diag`] (the last stage is scaled by `terminal_scale` as well). Default
    /// `q_diag` with the position weights ×80 (32000) and the yaw weight ×5 (10): the yaw
    /// stays free while the vehicle leans into the force and is brought back with the
    /// position.
    pub deadline_q_diag: [f64; NX],
}

impl Default for TransientWeights {
    fn default() -> Self {
        Self {
            trigger_force: 2.5,
            hold: 2.5,
            ignore_first_updates: 3,
            q_diag: [
                400.0, 400.0, 400.0, 2.0, 2.0, 2.0, 25.0, 25.0, 25.0, 0.5, 0.5, 0.5,
            ],
            terminal_scale: 10.0,
            r_diag: [0.01; NU],
            deadline: Some(1.4),
            deadline_q_diag: [
                32000.0, 32000.0, 32000.0, 2.0, 2.0, 10.0, 25.0, 25.0, 25.0, 0.5, 0.5, 0.5,
            ],
        }
    }
}

/// Check cost weights `(Q diagonal, R diagonal, terminal scale)`: Q and the terminal scale finite
/// and ≥ 0, R finite and > 0; `names` are those of Q, the terminal scale and R in the errors.
fn check_weights(
    (q_diag, r_diag, terminal_scale): (&[f64; NX], &[f64; NU], f64),
    [q_name, terminal_name, r_name]: [&'static str; 3],
) -> Result<()> {
    let bad = |name, value, reason| {
        Err(NmpcError::InvalidSetting {
            name,
            value,
            reason,
        })
    };
    let nonneg = |v: f64| v.is_finite() && v >= 0.0;
    if let Some(v) = q_diag.iter().find(|v| !nonneg(**v)) {
        return bad(q_name, *v, "entries must be finite and >= 0");
    }
    if !nonneg(terminal_scale) {
        return bad(terminal_name, terminal_scale, "must be finite and >= 0");
    }
    if let Some(v) = r_diag.iter().find(|v| !(v.is_finite() && **v > 0.0)) {
        return bad(r_name, *v, "entries must be finite and > 0");
    }
    Ok(())
}

/// Optional soft state/input constraints, each relaxed by a non-negative slack per stage so the
/// QP always stays feasible. A slack `s` costs `l1_weight·s + l2_weight·s²` in the objective.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SoftConstraints {
    /// Tilt limit `|φ|, |θ| ≤ tilt_max` on every predicted state [rad]. Default None (off).
    pub tilt_max: Option<f64>,
    /// Altitude floor `z ≥ altitude_min` on every predicted state [m]. Default None (off).
    pub altitude_min: Option<f64>,
    /// Input-rate limit `|U(k) − U(k−1)| ≤ input_rate_max·T` per rotor, with `U(−1)` the input
    /// applied last [rad²/s³]. Default None (off).
    pub input_rate_max: Option<f64>,
    /// Linear (exact-penalty) slack weight [cost units per slack unit]. Default 1e3.
    pub l1_weight: f64,
    /// Quadratic slack weight [cost units per slack unit²]. Default 1e2.
    pub l2_weight: f64,
    /// How obstacles are kept out of the plan when the controller has a scene
    /// ([`crate::Nmpc::with_scene`]; without one there are no obstacle rows at all).
    pub obstacles: ObstacleConstraints,
}

/// Obstacle constraints `clearance(p_k) ≥ margin` on every predicted position `p_k`
/// (k = 1..N), each stage's nearest surfaces linearised at every SQP iteration and relaxed by
/// one slack per stage (exact ℓ1 plus quadratic penalty, so the QP is always feasible).
/// Only surfaces whose clearance at the stage's predicted position is below `reach` get a row,
/// at most `slots` of them per stage: the QP grows with the obstacles in reach, not with the
/// scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ObstacleConstraints {
    /// Rows per stage: the most surfaces constrained at one predicted position [-], in 1..=32.
    /// Default 4.
    pub slots: usize,
    /// Clearance the plan keeps from every surface, on top of the vehicle radius [m], >= 0.
    /// Default 0.1.
    pub margin: f64,
    /// Surfaces with a clearance below this at a stage's predicted position are constrained
    /// there [m], > `margin`. Default 1.5.
    pub reach: f64,
    /// Linear (exact-penalty) weight of the obstacle slack [cost units per m]. Default 1e5:
    /// where the margin cannot be kept (a start too close to a pillar) the plan's clearance
    /// is then within millimetres of the largest any input sequence reaches
    /// (`benchmarks/pillar_starts.py`); at 1e4 (safe-control-gym's acados MPC) the tracking
    /// cost outweighed it and the plan touched a pillar it could have missed.
    pub l1_weight: f64,
    /// Quadratic weight of the obstacle slack [cost units per m²]. Default 1e4.
    pub l2_weight: f64,
    /// Keep the margin between the stages too: each stage's rows for the scene's obstacles
    /// (not the ground plane, not moving planes: a chord cannot dip into a half-space) ask for
    /// `margin + L²/(8(r + margin)) + |Δ²p|/8`, evaluated at the SQP iterate: `L²/(8(r +
    /// margin))` is the sagitta of the longer of the stage's two chords (`L`: the distance from
    /// its predicted position to its neighbours', the first stage's to the measured position;
    /// `r`: the vehicle radius) — a chord between two points that keep that much from a convex
    /// obstacle keeps `margin` from it (3.1 mm at 1 m/s and T = 0.1 s) —, and `|Δ²p|/8`, the
    /// largest second difference of the predicted positions around the stage over 8, how far
    /// a path of that acceleration leaves its chord (`a·T²/8`). Default false (the constraint at the
    /// stages only, as stated); the tuned preset sets it: with it every tuned flight of
    /// `benchmarks/bench_obstacles.py` keeps the margin along its dense path, without it the
    /// path cut in by 1–2 mm between stages (docs/obstacles.md). (On the paper preset, whose
    /// Euler model mispredicts the plant, it left 2 of 20 figure-8-pillars flights stuck
    /// behind a pillar.)
    pub between_samples: bool,
}

impl Default for ObstacleConstraints {
    fn default() -> Self {
        Self {
            slots: 4,
            margin: 0.1,
            reach: 1.5,
            l1_weight: 1e5,
            l2_weight: 1e4,
            between_samples: false,
        }
    }
}

impl Default for SoftConstraints {
    fn default() -> Self {
        Self {
            tilt_max: None,
            altitude_min: None,
            input_rate_max: None,
            l1_weight: 1e3,
            l2_weight: 1e2,
            obstacles: ObstacleConstraints::default(),
        }
    }
}

impl SoftConstraints {
    /// Number of slack variables per stage implied by the enabled constraints.
    pub fn slacks_per_stage(&self) -> usize {
        usize::from(self.tilt_max.is_some())
            + usize::from(self.altitude_min.is_some())
            + usize::from(self.input_rate_max.is_some())
    }
}

/// Every option of the NMPC. `Default` is the seed's preset ([`NmpcSettings::paper`]).
///
/// ```
/// use quadnmpc_nmpc::NmpcSettings;
/// let s = NmpcSettings::tuned();
/// assert!(s.validate().is_ok());
/// let json = serde_json::to_string(&s).unwrap();
/// let back: NmpcSettings = serde_json::from_str(&json).unwrap();
/// assert_eq!(back, s);
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NmpcSettings {
    /// Prediction horizon N [steps]. Default 18 (seed).
    pub horizon: usize,
    /// Sampling time T of the prediction model and the controller [s]. Default 0.1 (seed).
    pub dt: f64,
    /// Integrator of the prediction model `X(k+1) = f(X(k), U(k))`. Default Euler (seed).
    pub integrator: Integrator,
    /// Integration substeps per sampling time in the prediction model [-]. Default 1.
    pub substeps: usize,
    /// Diagonal of the state weight Q over `[x, y, z, φ, θ, ψ, ẋ, ẏ, ż, φ̇, θ̇, ψ̇]`
    /// [1/m², 1/rad², s²/m², s²/rad²]. Default `[5, 5, 5, 1, 1, 1, 0, …, 0]` (seed).
    pub q_diag: [f64; NX],
    /// Multiplier of Q at the last stage i = N [-]. Default 1 (seed: same Q on every stage).
    pub terminal_scale: f64,
    /// Diagonal of the input weight R [1/(rad²/s²)²]. Default `[0.1; 4]` (seed).
    pub r_diag: [f64; NU],
    /// What the input cost is measured against. Default `Zero` (seed: absolute U).
    pub input_cost_ref: InputCostRef,
    /// Attitude part of the reference states. Default `Zero` (seed: φ = θ = 0, rates 0).
    pub attitude_ref: AttitudeRef,
    /// Lower input bound U_min per rotor [rad²/s²]. Default `[0; 4]` (seed).
    pub u_min: [f64; NU],
    /// Upper input bound U_max per rotor [rad²/s²]. Default `[100; 4]` (seed).
    pub u_max: [f64; NU],
    /// Full SQP or real-time iteration. Default `Full`.
    pub mode: SqpMode,
    /// In `Rti` mode, solve a call that has no previous plan to start from (the first call,
    /// after [`crate::Nmpc::reset`] or a time jump) by full SQP iterations, so that the real-time
    /// iterations start from a converged plan instead of the hover guess [-]. Default true.
    pub rti_converge_cold_start: bool,
    /// Maximum SQP iterations (QPs) per solve in `Full` mode, at most [`MAX_SQP_ITERATIONS`] [-].
    /// Default 10.
    pub max_sqp_iterations: u32,
    /// Scaled KKT tolerance (stationarity / (1 + ‖q‖∞), defects, complementarity), in
    /// [1e-12, 1] [-]. Default 1e-5.
    pub tol_kkt: f64,
    /// Step tolerance on `‖α·Δz‖∞`, in [1e-14, 1] [mixed units: m, rad, m/s, rad/s, rad²/s²].
    /// Default 1e-6.
    pub tol_step: f64,
    /// Hessian of the SQP subproblems. Default `Exact` (measured on the paper preset's closed
    /// loops: 2.1–2.6 instead of 4.1–5.6 SQP iterations per step; the tuned preset sets
    /// `GaussNewton`, see `ABLATION.md`). `Exact` applies to warm-started solves; a cold start
    /// (no previous plan) and a solve whose KKT residual stops contracting use Gauss–Newton.
    pub hessian: HessianApprox,
    /// Gauss–Newton iterations of a full-SQP solve that may, in a row, keep the Jacobians of
    /// the last QP that was condensed afresh instead of the ones at the new iterate [-]. Such an
    /// iteration solves the QP with the kept Jacobians and the adjoint correction
    /// `q − (∂c/∂z − ∂c̃/∂z)ᵀλ` (and the defects' right-hand side at the new point), so that its
    /// fixed point is the true KKT point (the KKT test is always the true one: it needs only the
    /// products of the new Jacobians with the multipliers, which such an iteration computes by
    /// reverse accumulation through the model steps, without forming the Jacobians). It
    /// reuses the condensed Hessian and, with an unchanged working set, its Cholesky factor
    /// (only the shortcut answers it). Its step is taken only if the full step passes the
    /// Armijo test of the line search, else the iteration is redone with new Jacobians. Only in
    /// solves from a cold start (warm-started ones take one or two iterations; in
    /// [`crate::label_trajectories`], which labels and does not control, in its warm-started
    /// solves as well), and not right
    /// after a reused iteration that contracted the KKT residual by less than a factor 4. 0: off.
    /// Default 10: on the random cold starts of `bench_nmpc.py`'s batch it labels 1.56–1.65× as
    /// fast with more labels converged within the iteration cap; on states of closed-loop
    /// rollouts, where Gauss–Newton converges in 2–4 iterations, it takes more iterations and
    /// still runs 1.18–1.23× as fast (`rust/nmpc/ABLATION.md`, "Jacobian reuse"). The
    /// converged labels are the same to the tolerance.
    pub jacobian_reuse: u32,
    /// Trust region on each QP's input step in solves that start from the shifted previous plan
    /// (cold starts, and solves while [`TransientWeights`] are on, use the plain bounds): the
    /// QP's bounds become
    /// `max(U_min, Ū − r) ≤ U ≤ min(U_max, Ū + r)` around the iterate `Ū`, per rotor; `None`: the
    /// plain bounds [rad²/s²]. The converged point is unchanged (the KKT test uses the true
    /// bounds), but Clarabel needs fewer interior-point iterations when no bound is far from the
    /// solution (measured with U_max = 100: 9.0 → 5.9–6.7 per QP on the paper preset's spiral,
    /// 12.8 → 9.7–10.5 on its figure-8, 4.8 → 3.5 on the tuned spiral). Default `Some(10)`;
    /// [`NmpcSettings::rti`] sets `None`.
    pub qp_input_step_max: Option<f64>,
    /// Backtracking line search on the ℓ1 merit `J + μ‖defects‖₁` in `Full` mode [-]. Default true.
    pub line_search: bool,
    /// Armijo sufficient-decrease constant [-]. Default 1e-4.
    pub armijo: f64,
    /// Backtracking factor of the line search [-]. Default 0.5.
    pub backtrack: f64,
    /// Smallest step length tried by the line search [-]. Default 1/64.
    pub min_step: f64,
    /// Initialise each solve from the previous solution shifted by one step [-]. Default true.
    pub warm_start: bool,
    /// Offset-free disturbance estimation. Default off.
    pub estimator: EstimatorSettings,
    /// Peak-aware weights while the disturbance estimate jumps. Default none.
    pub transient: Option<TransientWeights>,
    /// Optional soft constraints. Default none.
    pub soft: SoftConstraints,
    /// Clarabel options.
    pub qp: QpSettings,
}

impl Default for NmpcSettings {
    fn default() -> Self {
        let mut q_diag = [0.0; NX];
        q_diag[..3].copy_from_slice(&[5.0; 3]);
        q_diag[3..6].copy_from_slice(&[1.0; 3]);
        Self {
            horizon: 18,
            dt: 0.1,
            integrator: Integrator::Euler,
            substeps: 1,
            q_diag,
            terminal_scale: 1.0,
            r_diag: [0.1; NU],
            input_cost_ref: InputCostRef::Zero,
            attitude_ref: AttitudeRef::Zero,
            u_min: [0.0; NU],
            u_max: [100.0; NU],
            mode: SqpMode::Full,
            rti_converge_cold_start: true,
            max_sqp_iterations: 10,
            tol_kkt: 1e-5,
            tol_step: 1e-6,
            hessian: HessianApprox::Exact,
            jacobian_reuse: 10,
            qp_input_step_max: Some(10.0),
            line_search: true,
            armijo: 1e-4,
            backtrack: 0.5,
            min_step: 1.0 / 64.0,
            warm_start: true,
            estimator: EstimatorSettings::default(),
            transient: None,
            soft: SoftConstraints::default(),
            qp: QpSettings::default(),
        }
    }
}

impl NmpcSettings {
    /// The seed paper's OCP exactly: N = 18, T = 0.1 s, one Euler step per stage,
    /// Q = diag(5,5,5,1,1,1, 0…), R = 0.1·I on absolute U, U ∈ [0, 100]⁴, zero attitude reference.
    pub fn paper() -> Self {
        Self::default()
    }

    /// The project's tuned preset (see `rust/nmpc/ABLATION.md` for the effect of each option):
    ///
    /// * (a) RK4 prediction model, one step of T (2 or 4 substeps give the same closed-loop
    ///   errors to 0.1 mm at up to twice the Jacobian cost);
    /// * (b) input cost around the flatness feed-forward (hover thrust plus the thrust and moments
    ///   the reference and the estimated disturbance need) instead of absolute U;
    /// * (c) flat (differential-flatness) attitude references;
    /// * (d) velocity and rate weights, heavier position weights;
    /// * (e) offset-free tracking with a force observer that also estimates the input gains
    ///   (thrust over mass, moments over inertia), so that a plant with other parameters than
    ///   the model is flown with the right model instead of a wrench that follows the input; no
    ///   torque estimate (with it the transients on mismatched plants are worse; both measured
    ///   in `ABLATION.md`, "Model mismatch");
    /// * (g) peak-aware [`TransientWeights`] (position 400, R = 0.01·I, terminal ×10 for 2.5 s
    ///   after the force estimate jumps by more than 2.5 N, and a recovery deadline 1.4 s after
    ///   a confirmed jump): after the seed's 5 N step the error is back under 0.03 m in 1.5
    ///   instead of 1.7 s, and on a plant with 20 % less mass than the model in 1.6 instead of
    ///   2.4 s (peak 0.375 m; 0.377 m without them, 0.363 m without the deadline); they never
    ///   switch on without a disturbance step (`ABLATION.md`, "Disturbance estimation");
    /// * Gauss–Newton Hessian (the exact one is slower here: RK4 second derivatives cost more
    ///   than the iterations they save, which are ≈1.1 per step already);
    ///
    /// (f) soft constraints (tilt limit, altitude floor, input-rate limit) are available in
    /// [`SoftConstraints`] but off: they are inactive on the seed's tasks and cost QP time;
    /// with a scene, the obstacle rows keep the margin between the stages too
    /// ([`ObstacleConstraints::between_samples`]).
    pub fn tuned() -> Self {
        Self {
            integrator: Integrator::Rk4,
            substeps: 1,
            q_diag: [
                250.0, 250.0, 250.0, 2.0, 2.0, 2.0, 25.0, 25.0, 25.0, 0.5, 0.5, 0.5,
            ],
            terminal_scale: 5.0,
            r_diag: [0.05; NU],
            input_cost_ref: InputCostRef::Feedforward,
            attitude_ref: AttitudeRef::Flat,
            hessian: HessianApprox::GaussNewton,
            estimator: EstimatorSettings {
                enabled: true,
                estimate_torque: false,
                estimate_input_gains: true,
                ..EstimatorSettings::default()
            },
            transient: Some(TransientWeights::default()),
            soft: SoftConstraints {
                obstacles: ObstacleConstraints {
                    between_samples: true,
                    ..ObstacleConstraints::default()
                },
                ..SoftConstraints::default()
            },
            ..Self::default()
        }
    }

    /// The same settings in real-time-iteration mode: one QP per step, full step, Gauss–Newton
    /// Hessian (measured on the paper preset: the exact one costs 25 % more per step for 0.4–0.8
    /// mm less error), no input trust region (a single step must not be truncated: with r = 10
    /// the tuned figure-8's transient error grows from 0.031 to 0.047 m), and Clarabel tolerances loosened to 1e-5 (measured: 5.1 instead of 6.0
    /// interior-point iterations per QP, −15 % time, identical closed-loop error on the
    /// figure-8).
    pub fn rti(mut self) -> Self {
        self.mode = SqpMode::Rti;
        self.hessian = HessianApprox::GaussNewton;
        self.qp_input_step_max = None;
        self.qp.tol_gap_abs = 1e-5;
        self.qp.tol_gap_rel = 1e-5;
        self.qp.tol_feas = 1e-5;
        self
    }

    /// Check every field; returns the first violation.
    pub fn validate(&self) -> Result<()> {
        fn bad(name: &'static str, value: f64, reason: &'static str) -> Result<()> {
            Err(NmpcError::InvalidSetting {
                name,
                value,
                reason,
            })
        }
        let pos = |v: f64| v.is_finite() && v > 0.0;
        let nonneg = |v: f64| v.is_finite() && v >= 0.0;
        if self.horizon == 0 || self.horizon > 1000 {
            return bad("horizon", self.horizon as f64, "must be in 1..=1000");
        }
        if !pos(self.dt) {
            return bad("dt", self.dt, "must be finite and > 0");
        }
        if self.substeps == 0 || self.substeps > 1000 {
            return bad("substeps", self.substeps as f64, "must be in 1..=1000");
        }
        check_weights(
            (&self.q_diag, &self.r_diag, self.terminal_scale),
            ["q_diag", "terminal_scale", "r_diag"],
        )?;
        for j in 0..NU {
            if !self.u_min[j].is_finite() || !self.u_max[j].is_finite() {
                return bad("u_min/u_max", f64::NAN, "bounds must be finite");
            }
            if self.u_min[j] >= self.u_max[j] {
                return bad("u_min", self.u_min[j], "must be < u_max");
            }
        }
        // Bounds that keep one solve short (at most MAX_SQP_ITERATIONS × MAX_QP_ITERATIONS
        // interior-point iterations) and tolerances that floating point can meet.
        if self.max_sqp_iterations == 0 || self.max_sqp_iterations > MAX_SQP_ITERATIONS {
            return bad(
                "max_sqp_iterations",
                self.max_sqp_iterations as f64,
                "must be in 1..=1000",
            );
        }
        if !(self.tol_kkt.is_finite() && (MIN_TOLERANCE..=1.0).contains(&self.tol_kkt)) {
            return bad("tol_kkt", self.tol_kkt, "must be in [1e-12, 1]");
        }
        if !(self.tol_step.is_finite() && (MIN_STEP_TOLERANCE..=1.0).contains(&self.tol_step)) {
            return bad("tol_step", self.tol_step, "must be in [1e-14, 1]");
        }
        if let Some(r) = self.qp_input_step_max {
            if !pos(r) {
                return bad("qp_input_step_max", r, "must be finite and > 0");
            }
        }
        if !(self.armijo > 0.0 && self.armijo < 0.5) {
            return bad("armijo", self.armijo, "must be in (0, 0.5)");
        }
        if !(self.backtrack > 0.0 && self.backtrack < 1.0) {
            return bad("backtrack", self.backtrack, "must be in (0, 1)");
        }
        if !(self.min_step > 0.0 && self.min_step <= 1.0) {
            return bad("min_step", self.min_step, "must be in (0, 1]");
        }
        self.estimator.validate()?;
        if let Some(tw) = &self.transient {
            if !pos(tw.trigger_force) {
                return bad(
                    "transient.trigger_force",
                    tw.trigger_force,
                    "must be finite and > 0",
                );
            }
            if !nonneg(tw.hold) {
                return bad("transient.hold", tw.hold, "must be finite and >= 0");
            }
            check_weights(
                (&tw.q_diag, &tw.r_diag, tw.terminal_scale),
                [
                    "transient.q_diag",
                    "transient.terminal_scale",
                    "transient.r_diag",
                ],
            )?;
            if let Some(d) = tw.deadline {
                if !pos(d) {
                    return bad("transient.deadline", d, "must be finite and > 0");
                }
            }
            if let Some(v) = tw.deadline_q_diag.iter().find(|v| !nonneg(**v)) {
                return bad(
                    "transient.deadline_q_diag",
                    *v,
                    "entries must be finite and >= 0",
                );
            }
        }
        let s = &self.soft;
        if let Some(v) = s.tilt_max {
            if !(v > 0.0 && v < std::f64::consts::FRAC_PI_2) {
                return bad("soft.tilt_max", v, "must be in (0, π/2)");
            }
        }
        if let Some(v) = s.altitude_min {
            if !v.is_finite() {
                return bad("soft.altitude_min", v, "must be finite");
            }
        }
        if let Some(v) = s.input_rate_max {
            if !pos(v) {
                return bad("soft.input_rate_max", v, "must be finite and > 0");
            }
        }
        if !nonneg(s.l1_weight) {
            return bad("soft.l1_weight", s.l1_weight, "must be finite and >= 0");
        }
        if !pos(s.l2_weight) {
            return bad("soft.l2_weight", s.l2_weight, "must be finite and > 0");
        }
        let o = &s.obstacles;
        if !(1..=32).contains(&o.slots) {
            return bad("soft.obstacles.slots", o.slots as f64, "must be in 1..=32");
        }
        if !nonneg(o.margin) {
            return bad("soft.obstacles.margin", o.margin, "must be finite and >= 0");
        }
        if !(o.reach.is_finite() && o.reach > o.margin) {
            return bad(
                "soft.obstacles.reach",
                o.reach,
                "must be finite and > margin",
            );
        }
        if !nonneg(o.l1_weight) {
            return bad(
                "soft.obstacles.l1_weight",
                o.l1_weight,
                "must be finite and >= 0",
            );
        }
        if !pos(o.l2_weight) {
            return bad(
                "soft.obstacles.l2_weight",
                o.l2_weight,
                "must be finite and > 0",
            );
        }
        let q = &self.qp;
        if q.condensing && self.horizon > MAX_CONDENSED_HORIZON {
            return bad(
                "horizon",
                self.horizon as f64,
                "must be <= 100 with qp.condensing (the condensed QP is dense)",
            );
        }
        if q.max_iter == 0 || q.max_iter > MAX_QP_ITERATIONS {
            return bad("qp.max_iter", q.max_iter as f64, "must be in 1..=1000");
        }
        for (name, v) in [
            ("qp.tol_gap_abs", q.tol_gap_abs),
            ("qp.tol_gap_rel", q.tol_gap_rel),
            ("qp.tol_feas", q.tol_feas),
        ] {
            if !(v.is_finite() && (MIN_TOLERANCE..=1.0).contains(&v)) {
                return bad(name, v, "must be in [1e-12, 1]");
            }
        }
        Ok(())
    }

    /// Controller name: `nmpc-paper`, `nmpc-tuned`, their `-rti` variants, or `nmpc-custom`.
    pub fn preset_name(&self) -> &'static str {
        if *self == Self::paper() {
            "nmpc-paper"
        } else if *self == Self::tuned() {
            "nmpc-tuned"
        } else if *self == Self::paper().rti() {
            "nmpc-paper-rti"
        } else if *self == Self::tuned().rti() {
            "nmpc-tuned-rti"
        } else {
            "nmpc-custom"
        }
    }
}
