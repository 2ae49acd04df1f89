//! The controller's state across calls as a plain serde value ([`NmpcState`]), so that a
//! controller can be saved and restored (Python's `pickle` and `copy.deepcopy`) and the copy
//! solves bit for bit as the original would.
//!
//! What is kept is everything a later solve reads before overwriting it: the configuration,
//! the stored plan and its multipliers, the estimator's estimate, the last applied input, the
//! last solution, the wrench of the last call (reported by a fallback), the shortcut's working
//! set, what the QP solvers hold of `P`, the memory of the transient weights and, with a scene,
//! the obstacle-free twin's own state (`free.rs`). The iterate, the workspace and the QP data are
//! rewritten at the start of every solve and are rebuilt by [`Nmpc::new`].
//!
//! The Clarabel solvers are not saved: [`Nmpc::new`] sets them up on the same hover QP as the
//! original's construction did (so the equilibration, fixed at setup, is the same), and with
//! `qp.reuse_solver` they are never rebuilt afterwards (Clarabel's data updates cannot fail with
//! presolve and zero-dropping off); without it every QP builds its own. Each QP overwrites the
//! solver's `q`, `A`, `b`, and `P` whenever `P` differs from what the solver holds — which is
//! what `p_in_solver` and `p_stale` record.

use quadnmpc_plant::scene::Scene;
use quadnmpc_plant::{Input, QuadParams, State, Wrench};
use serde::{Deserialize, Serialize};

use super::hessian::SolverHessian;
use super::{Nmpc, NmpcSolution, TransientMemory};
use crate::error::{NmpcError, Result};
use crate::estimator::EstimatorMemory;
use crate::settings::NmpcSettings;

/// Format version of [`NmpcState`].
const VERSION: u32 = 1;

/// A snapshot of an [`Nmpc`]: configuration and memory across calls (see the module docs).
///
/// ```
/// use quadnmpc_nmpc::{Nmpc, NmpcSettings, ReferenceWindow};
/// use quadnmpc_plant::{QuadParams, Reference, State};
/// let r = Reference::Figure8;
/// let mut a = Nmpc::new(NmpcSettings::tuned(), QuadParams::default())?;
/// a.solve(&State::zeros(), 0.0, (&r).into());
/// let json = serde_json::to_string(&a.state()).unwrap();
/// let mut b = Nmpc::from_state(serde_json::from_str(&json).unwrap())?;
/// let (sa, sb) = (a.solve(&State::zeros(), 0.1, (&r).into()), b.solve(&State::zeros(), 0.1, (&r).into()));
/// assert_eq!(sa.u, sb.u); // bit for bit
/// # Ok::<(), quadnmpc_nmpc::NmpcError>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NmpcState {
    version: u32,
    settings: NmpcSettings,
    params: QuadParams,
    plan_z: Vec<f64>,
    plan_y: Vec<f64>,
    plan_t: Option<f64>,
    last_applied: Option<(f64, State, Input)>,
    u_prev_applied: Input,
    estimate: Wrench,
    /// The estimator's input gains and covariance (absent in states saved before they existed).
    #[serde(default)]
    estimator_memory: Option<EstimatorMemory>,
    last: Option<NmpcSolution>,
    wrench: Wrench,
    p_in_solver: SolverHessian,
    p_stale: bool,
    working_set: Option<Vec<Option<(usize, f64)>>>,
    /// The Riccati shortcut's general rows and free slacks (absent in states saved before
    /// they existed: none).
    #[serde(default)]
    general_working_set: Option<(Vec<usize>, Vec<bool>)>,
    /// Memory of the transient weights (absent in states saved before they existed).
    #[serde(default)]
    transient: TransientMemory,
    /// The scene of a controller built with one ([`Nmpc::with_scene`]).
    #[serde(default)]
    scene: Option<Scene>,
    /// The obstacle-free twin of a controller with a scene (its QP solvers' memory; absent in
    /// states saved before it existed: a fresh twin).
    #[serde(default)]
    free: Option<Box<NmpcState>>,
}

impl NmpcState {
    /// The settings of the saved controller.
    pub fn settings(&self) -> &NmpcSettings {
        &self.settings
    }
}

impl Nmpc {
    /// Snapshot of the configuration and of the memory across calls.
    pub fn state(&self) -> NmpcState {
        NmpcState {
            version: VERSION,
            settings: self.settings.clone(),
            params: self.params,
            plan_z: self.mem.plan_z.clone(),
            plan_y: self.mem.plan_y.clone(),
            plan_t: self.mem.plan_t,
            last_applied: self.mem.last_applied,
            u_prev_applied: self.mem.u_prev_applied,
            estimate: self.mem.estimator.estimate(),
            estimator_memory: Some(self.mem.estimator.memory()),
            last: self.mem.last.clone(),
            wrench: self.it.wrench,
            p_in_solver: self.p_in_solver,
            p_stale: self.solvers.p_stale,
            working_set: self.solvers.working_set().map(<[_]>::to_vec),
            general_working_set: self
                .solvers
                .general_working_set()
                .map(|(r, f)| (r.to_vec(), f.to_vec())),
            transient: self.mem.transient,
            scene: self.scene.clone(),
            free: self.free.as_ref().map(|twin| Box::new(twin.state())),
        }
    }

    /// A controller in the state `s` (built with [`Nmpc::new`], then given the saved memory).
    ///
    /// Errors: invalid settings or parameters, or a state whose sizes do not fit its own
    /// settings ([`NmpcError::Shape`]).
    pub fn from_state(s: NmpcState) -> Result<Self> {
        let shape = |name: &'static str, expected: usize, got: usize| NmpcError::Shape {
            name,
            expected: format!("{expected} values"),
            got: format!("{got} values"),
        };
        if s.version != VERSION {
            return Err(NmpcError::InvalidSetting {
                name: "state.version",
                value: s.version as f64,
                reason: "unsupported state version (expected 1)",
            });
        }
        let twin = match (s.free, s.scene.is_some()) {
            (Some(f), true)
                if f.scene.is_none() && f.settings == s.settings && f.params == s.params =>
            {
                Some(Box::new(Self::from_state(*f)?))
            }
            (None, _) => None,
            (Some(_), _) => {
                return Err(NmpcError::InvalidSetting {
                    name: "state.free",
                    value: f64::NAN,
                    reason: "must be the state of the same controller without a scene, and only \
                             with a scene",
                })
            }
        };
        let mut c = Self::build(s.settings, s.params, s.scene)?;
        if twin.is_some() {
            c.free = twin;
        }
        let (nz, m, n) = (c.st.lay.nz, c.st.lay.m(), c.st.lay.n);
        if s.plan_z.len() != nz {
            return Err(shape("state.plan_z", nz, s.plan_z.len()));
        }
        if s.plan_y.len() != m {
            return Err(shape("state.plan_y", m, s.plan_y.len()));
        }
        if let Some(last) = &s.last {
            if last.u_pred.len() != n || last.x_pred.len() != n + 1 {
                return Err(shape("state.last.u_pred", n, last.u_pred.len()));
            }
        }
        let expected = c.solvers.working_set().map_or(0, <[_]>::len);
        match (s.working_set.as_deref(), c.solvers.working_set().is_some()) {
            (Some(ws), true) => {
                if c.solvers.set_working_set(ws) != Some(true) {
                    return Err(shape("state.working_set", expected, ws.len()));
                }
            }
            (None, false) => {}
            (None, true) => return Err(shape("state.working_set", expected, 0)),
            (Some(ws), false) => return Err(shape("state.working_set", 0, ws.len())),
        }
        if let Some((rows, free)) = &s.general_working_set {
            let slacks = c.solvers.general_working_set().map_or(0, |(_, f)| f.len());
            if c.solvers.set_general_working_set(rows, free) != Some(true) {
                return Err(shape("state.general_working_set", slacks, free.len()));
            }
        }
        c.mem.plan_z = s.plan_z;
        c.mem.plan_y = s.plan_y;
        c.mem.plan_t = s.plan_t;
        c.mem.last_applied = s.last_applied;
        c.mem.u_prev_applied = s.u_prev_applied;
        c.mem.estimator.set_estimate(s.estimate);
        if let Some(m) = &s.estimator_memory {
            c.mem.estimator.set_memory(m);
        }
        c.it.model = c.mem.estimator.model_params(&c.params);
        c.mem.last = s.last;
        c.it.wrench = s.wrench;
        c.mem.transient = TransientMemory {
            on: false,
            late_from: None,
            ..s.transient
        };
        let on = s.transient.on && c.settings.transient.is_some();
        c.load_weights(on, s.transient.late_from);
        c.p_in_solver = s.p_in_solver;
        // This Clarabel was set up with the settings' weights.
        c.solvers.p_stale = s.p_stale || on;
        Ok(c)
    }
}
