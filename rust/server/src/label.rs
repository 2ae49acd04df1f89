//! The label op ([`crate::protocol::Op::Label`]): NMPC inputs for a batch of states, solved on
//! the current rayon pool, and the response that carries them.

use quadnmpc_env::NA;
use quadnmpc_nmpc::{solve_batch, BatchReference, SolveStatus};
use quadnmpc_plant::NX;

use crate::names::Limits;
use crate::plan::{bad, Failure, LabelResult, Result};
use crate::protocol::{self, LabelSpec, ReferenceKind, RequestHeader, Status};

/// Perform a label request (see [`protocol::label`]) on the current rayon pool.
pub fn label(h: &RequestHeader, body: &[u8], limits: &Limits) -> Result<LabelResult> {
    let n = h.count as usize;
    if n > limits.max_label_items {
        return Err(Failure::new(
            Status::Limit,
            format!(
                "{n} items are above the server's max_label_items {}",
                limits.max_label_items
            ),
        ));
    }
    let json_len = h.arg as usize;
    let spec_bytes = body.get(..json_len).ok_or_else(|| {
        bad(format!(
            "label JSON of {json_len} bytes does not fit the body"
        ))
    })?;
    let spec: LabelSpec = serde_json::from_slice(spec_bytes).map_err(|e| {
        Failure::new(
            Status::InvalidParameter,
            format!("invalid label request: {e}"),
        )
    })?;
    let settings = spec.settings;
    let params = spec.params.unwrap_or_default();
    let rest = &body[protocol::aligned(json_len).min(body.len())..];
    let horizon = settings.horizon;
    let width = spec.reference.width();
    let floats = n * NX + n + n * horizon * width;
    if rest.len() != floats * 8 {
        return Err(Failure::new(
            Status::Shape,
            format!(
                "{n} items need {} bytes of states, times and references, got {}",
                floats * 8,
                rest.len()
            ),
        ));
    }
    let values: Vec<f64> = bytemuck::pod_collect_to_vec(rest);
    let (states, tail) = values.split_at(n * NX);
    let (times, windows) = tail.split_at(n);
    if let Some(k) = states
        .iter()
        .chain(times)
        .chain(windows)
        .position(|v| !v.is_finite())
    {
        return Err(Failure::new(
            Status::NonFinite,
            format!("value {k} of the label request is not finite"),
        ));
    }
    let reference;
    let br = match spec.reference {
        ReferenceKind::Task => {
            // The lookup `Nmpc.solve_batch` makes of a task name, so its errors are the same.
            reference =
                quadnmpc_plant::Reference::by_name(spec.task.as_deref().unwrap_or("figure8"))
                    .map_err(|e| Failure::new(Status::of_plant(&e), e.to_string()))?;
            BatchReference::Trajectory(&reference)
        }
        ReferenceKind::States => BatchReference::States(windows),
        ReferenceKind::Positions => BatchReference::Positions(windows),
    };
    let mut u = vec![0.0; n * NA];
    let items = solve_batch(&settings, &params, states, times, br, &mut u)?;
    let code = |s: SolveStatus| SolveStatus::ALL.iter().position(|&x| x == s).unwrap_or(0) as u8;
    Ok(LabelResult {
        u,
        status: items.iter().map(|i| code(i.status)).collect(),
        fallback: items.iter().map(|i| i.fallback).collect(),
        cost: items.iter().map(|i| i.cost).collect(),
        iterations: items.iter().map(|i| i.sqp_iterations).collect(),
    })
}
