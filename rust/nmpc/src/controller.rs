//! [`quadnmpc_plant::sim::Controller`] for [`Nmpc`], so the NMPC runs in the plant's simulator.

use quadnmpc_plant::sim::{ControlInfo, Controller};
use quadnmpc_plant::{Input, Reference, State};

use crate::sqp::{Nmpc, ReferenceWindow, SolveStatus};

impl Controller for Nmpc {
    /// `nmpc-paper`, `nmpc-tuned` (and `-rti` variants) for the presets, else `nmpc-custom`.
    fn name(&self) -> String {
        self.settings().preset_name().to_string()
    }

    fn reset(&mut self) {
        Nmpc::reset(self);
    }

    /// Never fails: a failed solve yields its flagged fallback input (see [`Nmpc::solve`]).
    fn control(
        &mut self,
        t: f64,
        state: &State,
        reference: &Reference,
    ) -> quadnmpc_plant::Result<Input> {
        Ok(self
            .solve(state, t, ReferenceWindow::Trajectory(reference))
            .u)
    }

    fn last_info(&self) -> ControlInfo {
        match self.last_solution() {
            Some(s) => ControlInfo {
                iterations: s.sqp_iterations,
                qp_iterations: s.qp_iterations,
                fallback: s.fallback,
                converged: matches!(s.status, SolveStatus::Converged | SolveStatus::RtiStep),
            },
            None => ControlInfo::default(),
        }
    }
}
