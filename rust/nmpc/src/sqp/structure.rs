//! What is fixed when the controller is built: the variable layout, the sparsity patterns of the
//! model Jacobians and of the QP matrices (every structural nonzero stored, also when its value
//! is zero), the constant cost Hessian and the constant inequality rows.

use quadnmpc_plant::dynamics::{PHI, THETA, Z};
use quadnmpc_plant::{step_substeps_jacobians, Input, QuadParams, State, Wrench, NU, NX};

use super::W;
use crate::qp::{Layout, PatternMatrix};
use crate::settings::{HessianApprox, NmpcSettings};

/// Structural nonzeros `(row, column)` of a Jacobian.
type Pattern = Vec<(usize, usize)>;

/// The QP's structure, fixed at setup.
#[derive(Debug, Clone)]
pub(super) struct Structure {
    /// Offsets of the blocks of `z` and of the constraint rows.
    pub lay: Layout,
    /// Diagonal of the cost Hessian (constant): `P = diag(pdiag)` with Gauss–Newton.
    pub pdiag: Vec<f64>,
    /// Structural nonzeros `(i, j)` of `∂f/∂X` (diagonal included) and of `∂f/∂U`.
    pub pat_a: Pattern,
    pub pat_b: Pattern,
    /// Triplet index in `A` of the first `A_k` entry of stage k (k ≥ 1) and of its `B_k` entries.
    pub trip_a: Vec<usize>,
    pub trip_b: Vec<usize>,
    /// Triplet index in `A` of stage k's obstacle rows: slot j's `(∂/∂x, ∂/∂y, ∂/∂z)` entries
    /// on `X_{k+1}` are at `trip_obs[k] + 3j + (0, 1, 2)` (empty without a scene).
    pub trip_obs: Vec<usize>,
    /// Exact Hessian: indices (into `[X_k, U_k]`) on which the dynamics are nonlinear, the first
    /// of them that is an input index, and the first off-diagonal `P` triplet of each stage.
    pub nl: Vec<usize>,
    pub nl_u: usize,
    /// The blocks of `∇²(λᵀf)` on `nl` (positions into it; see [`nonlinear_indices`]), and those
    /// of stage 0 (positions into its inputs `nl[nl_u..]`).
    pub blocks: Vec<Vec<usize>>,
    pub blocks0: Vec<Vec<usize>>,
    pub trip_p: Vec<usize>,
    /// Hover thrust clamped into the bounds [rad²/s²].
    pub hover: Input,
}

/// Deterministic pseudo-random numbers in [-1, 1) for the sparsity probes.
pub(super) fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

/// Hover thrust of `params`, clamped into the settings' input bounds.
pub(super) fn hover_of(settings: &NmpcSettings, params: &QuadParams) -> Input {
    let h = params.hover_input();
    Input::from_fn(|j, _| h.clamp(settings.u_min[j], settings.u_max[j]))
}

/// Index in `z` of entry `j` of the stage block `[X_k, U_k]` (`j ≥ NX` for k = 0).
pub(super) fn stage_index(lay: &Layout, k: usize, j: usize) -> usize {
    if j < NX {
        lay.x(k) + j
    } else {
        lay.u(k) + (j - NX)
    }
}

/// The cost weights of the OCP: Q and R diagonals, the terminal scale, and the Q diagonal of
/// the stages from `late.0` on (those predicted at or after the transient deadline).
#[derive(Clone, Copy)]
pub(super) struct Weights<'a> {
    pub q: &'a [f64; NX],
    pub r: &'a [f64; NU],
    pub terminal_scale: f64,
    pub late: Option<(usize, &'a [f64; NX])>,
}

impl<'a> Weights<'a> {
    /// The Q diagonal and its scale on `X_{k+1}` (k = 0..N−1; the last stage is terminal).
    pub fn stage(&self, k: usize, n: usize) -> (&'a [f64; NX], f64) {
        let q = match self.late {
            Some((from, late)) if k >= from => late,
            _ => self.q,
        };
        (q, if k + 1 == n { self.terminal_scale } else { 1.0 })
    }
}

/// The cost weights in use: the settings' `q_diag`, `r_diag`, `terminal_scale`, or those of
/// [`crate::TransientWeights`] while they are on (`transient_on`), with their deadline weights
/// from stage `late_from` on.
pub(super) fn weights(
    settings: &NmpcSettings,
    transient_on: bool,
    late_from: Option<usize>,
) -> Weights<'_> {
    match &settings.transient {
        Some(tw) if transient_on => Weights {
            q: &tw.q_diag,
            r: &tw.r_diag,
            terminal_scale: tw.terminal_scale,
            late: late_from.map(|k| (k, &tw.deadline_q_diag)),
        },
        _ => Weights {
            q: &settings.q_diag,
            r: &settings.r_diag,
            terminal_scale: settings.terminal_scale,
            late: None,
        },
    }
}

/// Write the diagonal of the cost Hessian for the weights `w` into `pdiag` (length `nz`):
/// `P = 2·diag(weights)`, so that `½zᵀPz + qᵀz + const = J`.
pub(super) fn cost_diagonal(
    settings: &NmpcSettings,
    lay: &Layout,
    w: Weights<'_>,
    pdiag: &mut [f64],
) {
    let n = lay.n;
    for k in 0..n {
        for j in 0..NU {
            pdiag[lay.u(k) + j] = 2.0 * w.r[j];
        }
        let (q_diag, scale) = w.stage(k, n);
        for i in 0..NX {
            pdiag[lay.x(k + 1) + i] = 2.0 * q_diag[i] * scale;
        }
        for j in 0..lay.ns {
            pdiag[lay.slack(k, j)] = 2.0 * slack_weights(settings, lay, j).1;
        }
    }
}

/// The `(linear, quadratic)` penalty weights of slack `j` of a stage: the obstacle slack's own,
/// else the soft constraints' shared ones.
pub(super) fn slack_weights(settings: &NmpcSettings, lay: &Layout, j: usize) -> (f64, f64) {
    let soft = &settings.soft;
    if lay.s_obs == Some(j) {
        (soft.obstacles.l1_weight, soft.obstacles.l2_weight)
    } else {
        (soft.l1_weight, soft.l2_weight)
    }
}

/// The QP matrices with their fixed patterns, as built at setup.
pub(super) struct InitialQp {
    /// Hessian (upper triangle): the cost diagonal and the stage blocks' off-diagonal slots.
    pub p: PatternMatrix,
    /// Constraint matrix: defect rows (dynamic values zero), then the inequality rows.
    pub a: PatternMatrix,
    /// Right-hand side: defect rows zero, inequality rows at their constant values.
    pub b: Vec<f64>,
}

impl Structure {
    /// Probe the model's sparsity and lay out the QP (see the module docs), with obstacle rows
    /// iff `obstacles`.
    pub fn new(settings: &NmpcSettings, params: &QuadParams, obstacles: bool) -> (Self, InitialQp) {
        let lay = Layout::new(settings, obstacles);
        let n = lay.n;
        let (pat_a, pat_b) = jacobian_patterns(settings, params);
        let (a, trip_a, trip_b, trip_obs) = constraint_matrix(&lay, &pat_a, &pat_b);
        let b = inequality_rhs(settings, &lay);

        let mut pdiag = vec![0.0; lay.nz];
        cost_diagonal(settings, &lay, weights(settings, false, None), &mut pdiag);
        let (nl, blocks) = if settings.hessian == HessianApprox::Exact {
            nonlinear_indices(settings, params)
        } else {
            (Vec::new(), Vec::new())
        };
        let nl_u = nl.iter().position(|&j| j >= NX).unwrap_or(nl.len());
        // Stage 0 has no state block: its blocks are those on the inputs, shifted by `nl_u`.
        let blocks0 = blocks
            .iter()
            .map(|b| {
                b.iter()
                    .filter(|&&p| p >= nl_u)
                    .map(|&p| p - nl_u)
                    .collect::<Vec<_>>()
            })
            .filter(|b| !b.is_empty())
            .collect();
        let mut prow: Vec<usize> = (0..lay.nz).collect();
        let mut pcol = prow.clone();
        let mut pval = pdiag.clone();
        let mut trip_p = vec![0; n];
        for (k, tp) in trip_p.iter_mut().enumerate() {
            *tp = prow.len();
            let act = if k == 0 { &nl[nl_u..] } else { &nl[..] };
            for a in 0..act.len() {
                for b in a + 1..act.len() {
                    prow.push(stage_index(&lay, k, act[a]));
                    pcol.push(stage_index(&lay, k, act[b]));
                    pval.push(0.0);
                }
            }
        }
        let p = PatternMatrix::new(lay.nz, lay.nz, &prow, &pcol, &pval);
        let structure = Self {
            hover: hover_of(settings, params),
            lay,
            pdiag,
            pat_a,
            pat_b,
            trip_a,
            trip_b,
            trip_obs,
            nl,
            nl_u,
            blocks,
            blocks0,
            trip_p,
        };
        (structure, InitialQp { p, a, b })
    }

    /// The blocks of stage k's curvature, as positions into [`Self::active`].
    pub fn curvature_blocks(&self, k: usize) -> &[Vec<usize>] {
        if k == 0 {
            &self.blocks0
        } else {
            &self.blocks
        }
    }

    /// The nonlinear indices active in stage k's block (k = 0 has no state block).
    pub fn active(&self, k: usize) -> &[usize] {
        if k == 0 {
            &self.nl[self.nl_u..]
        } else {
            &self.nl[..]
        }
    }
}

/// Structural sparsity of ∂f/∂X and ∂f/∂U: union of nonzeros at random points.
fn jacobian_patterns(settings: &NmpcSettings, params: &QuadParams) -> (Pattern, Pattern) {
    let mut ma = [[false; NX]; NX];
    let mut mb = [[false; NU]; NX];
    let mut seed = 0x5eed_u64;
    for _ in 0..4 {
        let x = State::from_fn(|_, _| lcg(&mut seed));
        let u = Input::from_fn(|_, _| 10.0 + 5.0 * lcg(&mut seed));
        let (_, a, b) = step_substeps_jacobians(
            settings.integrator,
            params,
            &x,
            &u,
            &Wrench::ZERO,
            settings.dt,
            settings.substeps,
        );
        for i in 0..NX {
            for j in 0..NX {
                ma[i][j] |= a[(i, j)] != 0.0;
            }
            for j in 0..NU {
                mb[i][j] |= b[(i, j)] != 0.0;
            }
        }
    }
    let pat_a = (0..NX)
        .flat_map(|i| (0..NX).map(move |j| (i, j)))
        .filter(|&(i, j)| ma[i][j] || i == j)
        .collect();
    let pat_b = (0..NX)
        .flat_map(|i| (0..NU).map(move |j| (i, j)))
        .filter(|&(i, j)| mb[i][j])
        .collect();
    (pat_a, pat_b)
}

/// Indices of `[X, U]` on which the Jacobians of the model depend (structural, probed at
/// random points), i.e. the rows/columns where `∇²(λᵀf)` can be nonzero; and the blocks of
/// `∇²(λᵀf)` on them: the connected components of its structural nonzeros (entry `(i, j)` is one
/// iff column `i` of `[∂f/∂X, ∂f/∂U]` depends on entry `j`, or column `j` on entry `i`), as
/// positions into the indices. Entries between two blocks are zero for every `λ` and point.
fn nonlinear_indices(
    settings: &NmpcSettings,
    params: &QuadParams,
) -> (Vec<usize>, Vec<Vec<usize>>) {
    // coupled[j][i]: column i of [A B] changes with entry j.
    let mut coupled = [[false; W]; W];
    let mut seed = 0x0e55_u64;
    for _ in 0..4 {
        let x = State::from_fn(|_, _| lcg(&mut seed));
        let u = Input::from_fn(|_, _| 10.0 + 5.0 * lcg(&mut seed));
        let jac = |x: &State, u: &Input| {
            let (_, a, b) = step_substeps_jacobians(
                settings.integrator,
                params,
                x,
                u,
                &Wrench::ZERO,
                settings.dt,
                settings.substeps,
            );
            (a, b)
        };
        let (a0, b0) = jac(&x, &u);
        for (j, row) in coupled.iter_mut().enumerate() {
            let (mut x1, mut u1) = (x, u);
            if j < NX {
                x1[j] += 1e-3;
            } else {
                u1[j - NX] += 1e-3;
            }
            let (a1, b1) = jac(&x1, &u1);
            for (i, flag) in row.iter_mut().enumerate() {
                *flag |= if i < NX {
                    a1.column(i) != a0.column(i)
                } else {
                    b1.column(i - NX) != b0.column(i - NX)
                };
            }
        }
    }
    let linked = |i: usize, j: usize| coupled[j][i] || coupled[i][j];
    let nl: Vec<usize> = (0..W).filter(|&j| (0..W).any(|i| linked(i, j))).collect();
    // Connected components by a flood fill over positions into `nl`.
    let mut block_of = vec![usize::MAX; nl.len()];
    let mut blocks: Vec<Vec<usize>> = Vec::new();
    for start in 0..nl.len() {
        if block_of[start] != usize::MAX {
            continue;
        }
        let id = blocks.len();
        let mut members = vec![start];
        block_of[start] = id;
        let mut next = 0;
        while next < members.len() {
            let a = members[next];
            next += 1;
            for b in 0..nl.len() {
                if block_of[b] == usize::MAX && linked(nl[a], nl[b]) {
                    block_of[b] = id;
                    members.push(b);
                }
            }
        }
        members.sort_unstable();
        blocks.push(members);
    }
    (nl, blocks)
}

/// The constraint matrix's triplets: defect rows `X_{k+1} − A_k X_k − B_k U_k` (values of
/// `A_k`, `B_k` zero until linearised), bound rows, soft-constraint rows, obstacle rows (their
/// position entries zero until linearised), slack sign rows. Returns the matrix and the triplet
/// offsets of each stage's `A_k`, `B_k` and obstacle rows.
fn constraint_matrix(
    lay: &Layout,
    pat_a: &[(usize, usize)],
    pat_b: &[(usize, usize)],
) -> (PatternMatrix, Vec<usize>, Vec<usize>, Vec<usize>) {
    let n = lay.n;
    let mut rows = Vec::new();
    let mut cols = Vec::new();
    let mut vals = Vec::new();
    let mut push = |r: usize, c: usize, v: f64| {
        rows.push(r);
        cols.push(c);
        vals.push(v);
    };
    let mut trip_a = vec![0; n];
    let mut trip_b = vec![0; n];
    let mut count = 0usize;
    for k in 0..n {
        let r0 = k * NX;
        if k >= 1 {
            trip_a[k] = count;
            for &(i, j) in pat_a {
                push(r0 + i, lay.x(k) + j, 0.0);
                count += 1;
            }
        }
        trip_b[k] = count;
        for &(i, j) in pat_b {
            push(r0 + i, lay.u(k) + j, 0.0);
            count += 1;
        }
        for i in 0..NX {
            push(r0 + i, lay.x(k + 1) + i, 1.0);
            count += 1;
        }
    }
    let rb = lay.meq;
    for k in 0..n {
        for j in 0..NU {
            push(rb + 2 * NU * k + j, lay.u(k) + j, 1.0);
            push(rb + 2 * NU * k + NU + j, lay.u(k) + j, -1.0);
        }
        if let Some(sj) = lay.s_tilt {
            let r = lay.row_tilt + 4 * k;
            let s = lay.slack(k, sj);
            for (o, (idx, sign)) in [(PHI, 1.0), (PHI, -1.0), (THETA, 1.0), (THETA, -1.0)]
                .into_iter()
                .enumerate()
            {
                push(r + o, lay.x(k + 1) + idx, sign);
                push(r + o, s, -1.0);
            }
        }
        if let Some(sj) = lay.s_alt {
            push(lay.row_alt + k, lay.x(k + 1) + Z, -1.0);
            push(lay.row_alt + k, lay.slack(k, sj), -1.0);
        }
        if let Some(sj) = lay.s_rate {
            let r = lay.row_rate + 2 * NU * k;
            let s = lay.slack(k, sj);
            for j in 0..NU {
                push(r + j, lay.u(k) + j, 1.0);
                push(r + NU + j, lay.u(k) + j, -1.0);
                if k >= 1 {
                    push(r + j, lay.u(k - 1) + j, -1.0);
                    push(r + NU + j, lay.u(k - 1) + j, 1.0);
                }
                push(r + j, s, -1.0);
                push(r + NU + j, s, -1.0);
            }
        }
        for j in 0..lay.ns {
            push(lay.row_slack + k * lay.ns + j, lay.slack(k, j), -1.0);
        }
    }
    // Obstacle rows `−g·p_{k+1} − s_k ≤ b`: the position entries of every slot first (so that
    // slot j of stage k is at `trip_obs[k] + 3j`), then their slack entries.
    let mut trip_obs = vec![0; if lay.s_obs.is_some() { n } else { 0 }];
    if let Some(sj) = lay.s_obs {
        for (k, t) in trip_obs.iter_mut().enumerate() {
            *t = rows.len();
            for j in 0..lay.obs_slots {
                for i in 0..3 {
                    rows.push(lay.row_obs + lay.obs_slots * k + j);
                    cols.push(lay.x(k + 1) + i);
                    vals.push(0.0);
                }
            }
        }
        for k in 0..n {
            for j in 0..lay.obs_slots {
                rows.push(lay.row_obs + lay.obs_slots * k + j);
                cols.push(lay.slack(k, sj));
                vals.push(-1.0);
            }
        }
    }
    let a = PatternMatrix::new(lay.m(), lay.nz, &rows, &cols, &vals);
    (a, trip_a, trip_b, trip_obs)
}

/// Constant right-hand sides of the inequality rows (the defect rows and the first stage's rate
/// rows are rewritten by each linearisation).
fn inequality_rhs(settings: &NmpcSettings, lay: &Layout) -> Vec<f64> {
    let rb = lay.meq;
    let mut b = vec![0.0; lay.m()];
    for k in 0..lay.n {
        for j in 0..NU {
            b[rb + 2 * NU * k + j] = settings.u_max[j];
            b[rb + 2 * NU * k + NU + j] = -settings.u_min[j];
        }
        if let Some(tmax) = settings.soft.tilt_max {
            for o in 0..4 {
                b[lay.row_tilt + 4 * k + o] = tmax;
            }
        }
        if let Some(zmin) = settings.soft.altitude_min {
            b[lay.row_alt + k] = -zmin;
        }
        if let Some(rate) = settings.soft.input_rate_max {
            for o in 0..2 * NU {
                b[lay.row_rate + 2 * NU * k + o] = rate * settings.dt;
            }
        }
        // An obstacle row without a surface: `0 ≤ 1`.
        for j in 0..lay.obs_slots {
            b[lay.row_obs + lay.obs_slots * k + j] = UNUSED_OBSTACLE_ROW;
        }
    }
    b
}

/// Right-hand side of an obstacle row that holds no surface (its coefficients are zero, so it
/// reads `−s ≤ 1`: never active).
pub(super) const UNUSED_OBSTACLE_ROW: f64 = 1.0;
