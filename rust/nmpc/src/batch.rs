//! Many independent OCPs solved in parallel (one controller per rayon worker).

use nalgebra::Vector3;
use quadnmpc_plant::{QuadParams, Reference, State, NU, NX};
use rayon::prelude::*;

use crate::error::{NmpcError, Result};
use crate::settings::NmpcSettings;
use crate::sqp::{Nmpc, ReferenceWindow, SolveStatus};

/// Reference of a batch solve.
#[derive(Debug, Clone, Copy)]
pub enum BatchReference<'a> {
    /// One trajectory for every item (each sampled at its own `t + i·T`).
    Trajectory(&'a Reference),
    /// Per-item 12-state windows, row-major `[n, N, 12]`.
    States(&'a [f64]),
    /// Per-item position windows, row-major `[n, N, 3]` [m].
    Positions(&'a [f64]),
}

/// Outcome of one item of [`solve_batch`]: the flags of its [`crate::NmpcSolution`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BatchItem {
    /// How the item's solve ended.
    pub status: SolveStatus,
    /// The item's input is a fallback ([`crate::NmpcSolution::fallback`]; e.g. a QP failure on
    /// the first SQP iteration, but not on a later one).
    pub fallback: bool,
    /// OCP cost `J` of the item's plan ([`crate::NmpcSolution::cost`]; `NaN` for a fallback).
    pub cost: f64,
    /// SQP iterations of the item's solve ([`crate::NmpcSolution::sqp_iterations`]).
    pub sqp_iterations: u32,
}

impl BatchItem {
    /// The item of a solve that did not run (a fallback with status `status`).
    fn not_run(status: SolveStatus) -> Self {
        Self {
            status,
            fallback: true,
            cost: f64::NAN,
            sqp_iterations: 0,
        }
    }
}

/// Solve `n` independent OCPs (cold start, no estimator memory) in parallel with rayon.
///
/// `states` is row-major `[n, 12]`, `t` has `n` times [s], `out_u` receives `[n, 4]` inputs.
/// Returns one [`BatchItem`] (status and fallback flag) per item; every written input is finite and within bounds (a
/// failed item gets its fallback input). Errors only on invalid settings/parameters or shapes.
///
/// ```
/// use quadnmpc_nmpc::{solve_batch, BatchItem, BatchReference, NmpcSettings, SolveStatus};
/// use quadnmpc_plant::{QuadParams, Reference};
/// let states = vec![0.0; 3 * 12];
/// let t = [0.0, 1.0, 2.0];
/// let mut u = vec![0.0; 3 * 4];
/// let st = solve_batch(&NmpcSettings::paper(), &QuadParams::default(), &states, &t,
///     BatchReference::Trajectory(&Reference::Figure8), &mut u)?;
/// assert!(st.iter().all(|s| s.status == SolveStatus::Converged && !s.fallback));
/// assert!(u.iter().all(|v| (0.0..=100.0).contains(v)));
/// # Ok::<(), quadnmpc_nmpc::NmpcError>(())
/// ```
pub fn solve_batch(
    settings: &NmpcSettings,
    params: &QuadParams,
    states: &[f64],
    t: &[f64],
    reference: BatchReference<'_>,
    out_u: &mut [f64],
) -> Result<Vec<BatchItem>> {
    solve_batch_interruptible(settings, params, states, t, reference, out_u, &|| false)
}

/// [`solve_batch`], checking `interrupt` before each item and between the SQP iterations of
/// each solve (from any worker thread): once it returns `true`, the running solves stop with
/// [`SolveStatus::Interrupted`] (their iterate's input) and the items not yet started are
/// reported as `Interrupted` fallbacks (hover input). Never interrupted, the result is bit for
/// bit that of [`solve_batch`].
///
/// ```
/// use quadnmpc_nmpc::{solve_batch_interruptible, BatchReference, NmpcSettings, SolveStatus};
/// use quadnmpc_plant::{QuadParams, Reference};
/// let mut u = vec![0.0; 2 * 4];
/// let items = solve_batch_interruptible(&NmpcSettings::paper(), &QuadParams::default(),
///     &[0.0; 24], &[0.0, 0.0], BatchReference::Trajectory(&Reference::Spiral), &mut u, &|| true)?;
/// assert!(items.iter().all(|i| i.status == SolveStatus::Interrupted && i.fallback));
/// # Ok::<(), quadnmpc_nmpc::NmpcError>(())
/// ```
pub fn solve_batch_interruptible(
    settings: &NmpcSettings,
    params: &QuadParams,
    states: &[f64],
    t: &[f64],
    reference: BatchReference<'_>,
    out_u: &mut [f64],
    interrupt: &(dyn Fn() -> bool + Sync),
) -> Result<Vec<BatchItem>> {
    check_batch(settings, params, states, t, reference, out_u)?;
    let n_items = t.len();
    let horizon = settings.horizon;
    // Build once to surface setup errors, then clone per worker.
    let proto = Nmpc::new(settings.clone(), *params)?;
    drop(proto);
    let hover = params.hover_input();
    for (i, v) in out_u.iter_mut().enumerate() {
        *v = hover.clamp(settings.u_min[i % NU], settings.u_max[i % NU]);
    }
    let mut statuses = vec![BatchItem::not_run(SolveStatus::NonFiniteData); n_items];
    // One controller per block of items (a few blocks per thread): building an `Nmpc` sets up a
    // Clarabel solver and its factorisation, which costs more than a solve, so it must not happen
    // per item (rayon's `for_each_init` would call its init once per split job).
    let blocks_per_thread = 4;
    let block = n_items
        .div_ceil(rayon::current_num_threads().max(1) * blocks_per_thread)
        .max(1);
    out_u
        .par_chunks_mut(NU * block)
        .zip(statuses.par_chunks_mut(block))
        .enumerate()
        .for_each(|(b, (u_block, st_block))| {
            let Ok(mut nmpc) = Nmpc::new(settings.clone(), *params) else {
                return;
            };
            let items = u_block.chunks_exact_mut(NU).zip(st_block.iter_mut());
            for (j, (u_out, st)) in items.enumerate() {
                let i = b * block + j;
                if interrupt() {
                    *st = BatchItem::not_run(SolveStatus::Interrupted);
                    continue;
                }
                nmpc.reset();
                *st = solve_item(
                    &mut nmpc, states, t, reference, i, horizon, u_out, interrupt,
                );
            }
        });
    Ok(statuses)
}

/// Label states that lie along trajectories (rollouts, DAgger relabelling), each state
/// warm-started from the previous state's solution shifted in time, in parallel across
/// trajectories.
///
/// The rows of `states` `[n, 12]` / `t` `[n]` are consecutive trajectories of `lengths` rows
/// each (summing to `n`). Every label is the one a cold [`solve_batch`] converges to, to the
/// solver's tolerance (not bit for bit): the disturbance estimate stays zero and the applied
/// input is forgotten between states, as in a cold solve; only the initial guess (plan and
/// multipliers) carries over. A state whose time does not follow the previous one (a gap of a
/// horizon or more, or backwards) starts cold, as [`Nmpc::solve`] does.
///
/// ```
/// use quadnmpc_nmpc::{label_trajectories, BatchReference, NmpcSettings, SolveStatus};
/// use quadnmpc_plant::{QuadParams, Reference};
/// let t = [0.0, 0.1, 0.2, 0.0, 0.1];
/// let mut u = vec![0.0; 5 * 4];
/// let items = label_trajectories(&NmpcSettings::tuned(), &QuadParams::default(), &[0.0; 60],
///     &t, &[3, 2], BatchReference::Trajectory(&Reference::Figure8), &mut u)?;
/// assert!(items.iter().all(|i| !i.fallback && i.status != SolveStatus::QpFailure));
/// assert!(u.iter().all(|v| (0.0..=100.0).contains(v)));
/// # Ok::<(), quadnmpc_nmpc::NmpcError>(())
/// ```
pub fn label_trajectories(
    settings: &NmpcSettings,
    params: &QuadParams,
    states: &[f64],
    t: &[f64],
    lengths: &[usize],
    reference: BatchReference<'_>,
    out_u: &mut [f64],
) -> Result<Vec<BatchItem>> {
    label_trajectories_interruptible(
        settings,
        params,
        states,
        t,
        lengths,
        reference,
        out_u,
        &|| false,
    )
}

/// [`label_trajectories`], checking `interrupt` as [`solve_batch_interruptible`] does.
#[allow(clippy::too_many_arguments)]
pub fn label_trajectories_interruptible(
    settings: &NmpcSettings,
    params: &QuadParams,
    states: &[f64],
    t: &[f64],
    lengths: &[usize],
    reference: BatchReference<'_>,
    out_u: &mut [f64],
    interrupt: &(dyn Fn() -> bool + Sync),
) -> Result<Vec<BatchItem>> {
    check_batch(settings, params, states, t, reference, out_u)?;
    let n_items = t.len();
    if lengths.iter().sum::<usize>() != n_items {
        return Err(NmpcError::Shape {
            name: "lengths",
            expected: format!("trajectory lengths summing to {n_items}"),
            got: format!("a sum of {}", lengths.iter().sum::<usize>()),
        });
    }
    // A cold solve has no disturbance estimate and no estimator memory: off, the estimate stays
    // at zero whatever the previous state was.
    let mut settings = settings.clone();
    settings.estimator.enabled = false;
    drop(Nmpc::new(settings.clone(), *params)?);
    let hover = params.hover_input();
    for (i, v) in out_u.iter_mut().enumerate() {
        *v = hover.clamp(settings.u_min[i % NU], settings.u_max[i % NU]);
    }
    let mut statuses = vec![BatchItem::not_run(SolveStatus::NonFiniteData); n_items];
    // Disjoint output slices, one per trajectory.
    let mut jobs = Vec::with_capacity(lengths.len());
    let (mut u_rest, mut st_rest, mut first) = (&mut out_u[..], &mut statuses[..], 0usize);
    for &len in lengths {
        let (u, ur) = u_rest.split_at_mut(len * NU);
        let (st, sr) = st_rest.split_at_mut(len);
        jobs.push((first, u, st));
        (u_rest, st_rest, first) = (ur, sr, first + len);
    }
    let horizon = settings.horizon;
    let block = jobs
        .len()
        .div_ceil(rayon::current_num_threads().max(1) * 4)
        .max(1);
    jobs.par_chunks_mut(block).for_each(|chunk| {
        let Ok(mut nmpc) = Nmpc::new(settings.clone(), *params) else {
            return;
        };
        // Labels only: the warm-started solves reuse Jacobians as cold ones do (the warm column
        // of `bench_nmpc.py`'s trajectory table; docs/nmpc.md).
        nmpc.reuse_in_warm_solves = true;
        for (first, u_traj, st_traj) in chunk.iter_mut() {
            nmpc.reset();
            let items = u_traj.chunks_exact_mut(NU).zip(st_traj.iter_mut());
            for (j, (u_out, st)) in items.enumerate() {
                let i = *first + j;
                if interrupt() {
                    *st = BatchItem::not_run(SolveStatus::Interrupted);
                    continue;
                }
                nmpc.forget_applied_input();
                *st = solve_item(
                    &mut nmpc, states, t, reference, i, horizon, u_out, interrupt,
                );
            }
        }
    });
    Ok(statuses)
}

/// Solve item `i` of a batch with `nmpc` (in whatever warm-start state the caller left it):
/// its input goes to `u_out`, its flags are returned.
#[allow(clippy::too_many_arguments)]
fn solve_item(
    nmpc: &mut Nmpc,
    states: &[f64],
    t: &[f64],
    reference: BatchReference<'_>,
    i: usize,
    horizon: usize,
    u_out: &mut [f64],
    interrupt: &(dyn Fn() -> bool + Sync),
) -> BatchItem {
    let x = State::from_column_slice(&states[i * NX..(i + 1) * NX]);
    let mut buf = WindowBuffer::default();
    let window = buf.window(reference, i, horizon);
    let sol = nmpc.solve_interruptible(&x, t[i], window, &mut || interrupt());
    u_out.copy_from_slice(sol.u.as_slice());
    BatchItem {
        status: sol.status,
        fallback: sol.fallback,
        cost: sol.cost,
        sqp_iterations: sol.sqp_iterations,
    }
}

/// Shapes of a batch's arrays (and the settings and parameters) checked before any solve.
fn check_batch(
    settings: &NmpcSettings,
    params: &QuadParams,
    states: &[f64],
    t: &[f64],
    reference: BatchReference<'_>,
    out_u: &[f64],
) -> Result<()> {
    settings.validate()?;
    params.validate()?;
    let n_items = t.len();
    let horizon = settings.horizon;
    let shape = |name: &'static str, expected: String, got: usize| NmpcError::Shape {
        name,
        expected,
        got: format!("{got} values"),
    };
    if states.len() != n_items * NX {
        return Err(shape("states", format!("[{n_items}, 12]"), states.len()));
    }
    if out_u.len() != n_items * NU {
        return Err(shape("out_u", format!("[{n_items}, 4]"), out_u.len()));
    }
    match reference {
        BatchReference::States(r) if r.len() != n_items * horizon * NX => {
            return Err(shape(
                "reference",
                format!("[{n_items}, {horizon}, 12]"),
                r.len(),
            ));
        }
        BatchReference::Positions(r) if r.len() != n_items * horizon * 3 => {
            return Err(shape(
                "reference",
                format!("[{n_items}, {horizon}, 3]"),
                r.len(),
            ));
        }
        _ => {}
    }
    Ok(())
}

/// Owned storage for one item's reference window (per-item windows are copied out of the flat
/// batch arrays).
#[derive(Default)]
struct WindowBuffer {
    states: Vec<State>,
    positions: Vec<Vector3<f64>>,
}

impl WindowBuffer {
    /// Item `i`'s reference window.
    fn window<'a>(
        &'a mut self,
        reference: BatchReference<'a>,
        i: usize,
        horizon: usize,
    ) -> ReferenceWindow<'a> {
        match reference {
            BatchReference::Trajectory(r) => ReferenceWindow::Trajectory(r),
            BatchReference::States(r) => {
                let o = i * horizon * NX;
                self.states = (0..horizon)
                    .map(|k| State::from_column_slice(&r[o + k * NX..o + (k + 1) * NX]))
                    .collect();
                ReferenceWindow::States(&self.states)
            }
            BatchReference::Positions(r) => {
                let o = i * horizon * 3;
                self.positions = (0..horizon)
                    .map(|k| Vector3::from_column_slice(&r[o + k * 3..o + (k + 1) * 3]))
                    .collect();
                ReferenceWindow::Positions(&self.positions)
            }
        }
    }
}
