//! Experts: the action the project's NMPC (or its PID baseline) would apply in every env's
//! current state.

use std::sync::atomic::{AtomicBool, Ordering};

use nalgebra::Vector3;
use quadnmpc_nmpc::{Nmpc, NmpcSettings, NmpcState, ReferenceWindow, SolveStatus};
use quadnmpc_plant::pid::{Pid, PidGains};
use quadnmpc_plant::sim::Controller;
use quadnmpc_plant::{Input, QuadParams, Scene, State, Wrench, NX};
use rayon::prelude::*;
use serde::{Deserialize, Deserializer, Serialize, Serializer};

use crate::batch::{BatchEnv, NA};
use crate::config::SceneSource;
use crate::error::{EnvError, Result};

/// Which controller an [`Expert`] runs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub enum ExpertKind {
    /// The NMPC with these settings (e.g. [`NmpcSettings::paper`] or [`NmpcSettings::tuned`]).
    Nmpc(Box<NmpcSettings>),
    /// The plant crate's cascaded PID with these gains.
    Pid(PidGains),
}

/// One env's controller.
enum Ctrl {
    Nmpc(Box<Nmpc>),
    Pid(Box<Pid>),
}

impl Ctrl {
    /// The NMPC's last solution (None for a PID).
    fn last(&self) -> Option<&quadnmpc_nmpc::NmpcSolution> {
        match self {
            Ctrl::Nmpc(n) => n.last_solution(),
            Ctrl::Pid(_) => None,
        }
    }
}

/// One env's controller, episode counter, output input row and status.
type WorkItem<'a> = (
    usize,
    (
        (&'a mut Ctrl, &'a mut u64),
        (&'a mut [f64], &'a mut SolveStatus),
    ),
);

/// One controller per env of a [`BatchEnv`] (NMPC or PID, see [`ExpertKind`]), solved in
/// parallel.
///
/// With obstacles ([`crate::ObstacleConfig::scene`]) each NMPC keeps its plans out of its env's
/// scene of the episode ([`quadnmpc_nmpc::Nmpc::with_scene`]).
///
/// Each controller uses the env's nominal parameters (not the domain-randomised ones: the expert
/// sees the true state but not the true model), the env's `dt` and input bounds, and the task's
/// reference in the env's reference time (`phase + t`). A controller keeps its warm start (and, in
/// the tuned preset, its disturbance estimate) within an episode and forgets it when its env is
/// reset; before each solve it is told the input the env actually applied in the last step, so
/// the estimator stays right when another policy flies.
///
/// ```no_run
/// use quadnmpc_env::{BatchEnv, EnvConfig, Expert, ExpertKind};
/// use quadnmpc_nmpc::NmpcSettings;
/// let mut env = BatchEnv::new(EnvConfig::default(), 2)?;
/// env.reset(None)?;
/// let mut expert = Expert::new(ExpertKind::Nmpc(Box::new(NmpcSettings::paper())), &env)?;
/// let a = expert.actions(&env)?.to_vec();
/// env.step(&a)?;
/// # Ok::<(), quadnmpc_env::EnvError>(())
/// ```
pub struct Expert {
    controllers: Vec<Ctrl>,
    /// Several vehicles per world: each NMPC's last plan, for its neighbours' separation.
    plans: Plans,
    /// With true parameters: the kind (settings adapted to the env) each env's controller is
    /// rebuilt from, with that env's parameters, at the start of every episode.
    true_params: Option<ExpertKind>,
    episodes: Vec<u64>,
    inputs: Vec<f64>,
    actions: Vec<f32>,
    statuses: Vec<SolveStatus>,
}

/// The last predicted positions and velocities of every env's NMPC (`N + 1` each, from the
/// state it was solved at), the episode time they start at and the episode they belong to.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
struct Plans {
    horizon: usize,
    pos: Vec<[f64; 3]>,
    vel: Vec<[f64; 3]>,
    time: Vec<f64>,
    episode: Vec<Option<u64>>,
}

impl Plans {
    fn new(n: usize, horizon: usize) -> Self {
        Self {
            horizon,
            pos: vec![[0.0; 3]; n * (horizon + 1)],
            vel: vec![[0.0; 3]; n * (horizon + 1)],
            time: vec![0.0; n],
            episode: vec![None; n],
        }
    }

    /// True if the buffers fit `n` envs.
    fn fits(&self, n: usize) -> bool {
        let rows = n * (self.horizon + 1);
        self.pos.len() == rows
            && self.vel.len() == rows
            && self.time.len() == n
            && self.episode.len() == n
    }

    /// Keep env `j`'s plan of `sol` (solved at episode time `t` of `episode`).
    fn keep(&mut self, j: usize, sol: &quadnmpc_nmpc::NmpcSolution, t: f64, episode: u64) {
        let n = self.horizon;
        if sol.x_pred.len() != n + 1 {
            self.episode[j] = None;
            return;
        }
        for (k, x) in sol.x_pred.iter().enumerate() {
            self.pos[j * (n + 1) + k] = [x[0], x[1], x[2]];
            self.vel[j * (n + 1) + k] = [x[6], x[7], x[8]];
        }
        self.time[j] = t;
        self.episode[j] = Some(episode);
    }

    /// Env `j`'s predicted positions at the stages `1..=N` of a solve at episode time `t`
    /// (appended to `out`): its last plan shifted to `t`, extended at constant velocity past
    /// its end; without a plan of this episode, its state at constant velocity.
    fn predict(&self, env: &BatchEnv, j: usize, t: f64, out: &mut Vec<Vector3<f64>>) {
        let (n, dt) = (self.horizon, env.config().dt);
        let fresh = self.episode[j].is_some() && self.episode[j] == env.episode(j).ok();
        if !fresh {
            let x = &env.states()[j * NX..(j + 1) * NX];
            let (p, v) = (
                Vector3::new(x[0], x[1], x[2]),
                Vector3::new(x[6], x[7], x[8]),
            );
            out.extend((1..=n).map(|k| p + v * (k as f64 * dt)));
            return;
        }
        let shift = ((t - self.time[j]) / dt).round().max(0.0) as usize;
        let o = j * (n + 1);
        let (end, v) = (
            Vector3::from(self.pos[o + n]),
            Vector3::from(self.vel[o + n]),
        );
        out.extend((1..=n).map(|k| {
            let q = k + shift;
            if q <= n {
                Vector3::from(self.pos[o + q])
            } else {
                end + v * ((q - n) as f64 * dt)
            }
        }));
    }
}

/// Turn of the separating planes about z [rad] (see [`separate`]).
const RIGHT_HAND_TURN: f64 = 0.25;

/// Give vehicle `i`'s NMPC (of a world of `m`) the separating planes of its present neighbours
/// at every stage: halfway between the two vehicles' last plans (each shifted to now), moved by
/// `radius` towards `i` (buffered Voronoi cells), turned about z by [`RIGHT_HAND_TURN`]. Where the
/// two plans meet, the plane's normal is the direction between the current positions (or +z).
fn separate(nmpc: &mut Nmpc, env: &BatchEnv, plans: &Plans, i: usize, m: usize, radius: f64) {
    let n = plans.horizon;
    let t = env.times()[i];
    let mut own = Vec::with_capacity(n);
    plans.predict(env, i, t, &mut own);
    let (mut points, mut normals) = (Vec::with_capacity(m * n), Vec::with_capacity(m * n));
    let mut other = Vec::with_capacity(n);
    let x = env.states();
    let at = |j: usize| Vector3::new(x[j * NX], x[j * NX + 1], x[j * NX + 2]);
    let w = i / m;
    for j in (w * m..(w + 1) * m).filter(|&j| j != i) {
        if env.departed(j).unwrap_or(true) {
            continue;
        }
        other.clear();
        plans.predict(env, j, t, &mut other);
        let now = at(i) - at(j);
        for (a, b) in own.iter().zip(&other) {
            let d = a - b;
            let g = if d.norm() > 1e-9 {
                d.normalize()
            } else if now.norm() > 1e-9 {
                now.normalize()
            } else {
                Vector3::z()
            };
            // The right-hand rule: the plane turned about z by the same angle for both vehicles
            // of the pair (the two planes stay parallel, two radii apart), so that vehicles
            // meeting head-on both pass on their right instead of stopping face to face.
            let (s, c) = RIGHT_HAND_TURN.sin_cos();
            let g = Vector3::new(c * g.x + s * g.y, -s * g.x + c * g.y, g.z);
            normals.push(g);
            points.push((a + b) * 0.5 + g * radius);
        }
    }
    let _ = nmpc.set_moving_planes(&points, &normals);
}

/// The serialized form of one controller: the NMPC as its [`NmpcState`] in JSON (the state's
/// own format, which writes NaN and ±∞ as strings), the PID as itself.
#[derive(Serialize, Deserialize)]
enum CtrlState {
    Nmpc(String),
    Pid(Box<Pid>),
}

/// The serialized form of an [`Expert`].
#[derive(Serialize, Deserialize)]
struct ExpertState {
    controllers: Vec<CtrlState>,
    #[serde(default)]
    plans: Plans,
    #[serde(default)]
    true_params: Option<ExpertKind>,
    episodes: Vec<u64>,
    inputs: Vec<f64>,
    actions: Vec<f32>,
    statuses: Vec<SolveStatus>,
}

/// An expert serializes as its controllers' states (warm starts, estimates, integrators), so a
/// deserialized copy gives bit-identical actions on the same later calls.
impl Serialize for Expert {
    fn serialize<S: Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        use serde::ser::Error;
        let controllers = self
            .controllers
            .iter()
            .map(|c| match c {
                Ctrl::Nmpc(n) => serde_json::to_string(&n.state())
                    .map(CtrlState::Nmpc)
                    .map_err(S::Error::custom),
                Ctrl::Pid(p) => Ok(CtrlState::Pid(p.clone())),
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        ExpertState {
            controllers,
            plans: self.plans.clone(),
            true_params: self.true_params.clone(),
            episodes: self.episodes.clone(),
            inputs: self.inputs.clone(),
            actions: self.actions.clone(),
            statuses: self.statuses.clone(),
        }
        .serialize(s)
    }
}

impl<'de> Deserialize<'de> for Expert {
    fn deserialize<D: Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        use serde::de::Error;
        let st = ExpertState::deserialize(d)?;
        let n = st.controllers.len();
        if st.episodes.len() != n
            || st.inputs.len() != n * NA
            || st.actions.len() != n * NA
            || st.statuses.len() != n
        {
            return Err(D::Error::custom(
                "expert buffers do not match its controllers",
            ));
        }
        let controllers = st
            .controllers
            .into_iter()
            .map(|c| match c {
                CtrlState::Nmpc(json) => serde_json::from_str::<NmpcState>(&json)
                    .map_err(D::Error::custom)
                    .and_then(|s| Nmpc::from_state(s).map_err(D::Error::custom))
                    .map(|n| Ctrl::Nmpc(Box::new(n))),
                CtrlState::Pid(p) => Ok(Ctrl::Pid(p)),
            })
            .collect::<std::result::Result<Vec<_>, _>>()?;
        let plans = if st.plans.fits(n) {
            st.plans
        } else {
            Plans::new(n, horizon_of(&controllers))
        };
        Ok(Self {
            plans,
            controllers,
            true_params: st.true_params,
            episodes: st.episodes,
            inputs: st.inputs,
            actions: st.actions,
            statuses: st.statuses,
        })
    }
}

impl std::fmt::Debug for Expert {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Expert")
            .field("num_envs", &self.controllers.len())
            .finish_non_exhaustive()
    }
}

/// The NMPC horizon of `controllers` (0 for PIDs).
fn horizon_of(controllers: &[Ctrl]) -> usize {
    controllers
        .iter()
        .find_map(|c| match c {
            Ctrl::Nmpc(m) => Some(m.horizon()),
            Ctrl::Pid(_) => None,
        })
        .unwrap_or(0)
}

fn nmpc_err(e: quadnmpc_nmpc::NmpcError) -> EnvError {
    EnvError::Expert {
        env: 0,
        message: e.to_string(),
    }
}

/// Most obstacle slots per stage an expert's NMPC gets for its neighbours.
const MAX_SEPARATION_SLOTS: usize = 8;

/// `kind` with the env's `dt` and, for the NMPC, the input bounds its actions reach
/// ([`EnvConfig::input_bounds`](crate::EnvConfig::input_bounds)) and, with several vehicles per
/// world, an obstacle slot per neighbour (up to 8).
fn adapted(kind: ExpertKind, env: &BatchEnv) -> ExpertKind {
    let cfg = env.config();
    match kind {
        ExpertKind::Nmpc(mut settings) => {
            settings.dt = cfg.dt;
            let (lo, hi) = cfg.input_bounds();
            settings.u_min = [lo; 4];
            settings.u_max = [hi; 4];
            settings.soft.obstacles.margin = cfg.obstacles.expert_margin;
            if cfg.swarm.is_multi() {
                // Room for the nearest neighbours at every stage.
                let o = &mut settings.soft.obstacles;
                o.slots = o
                    .slots
                    .max((cfg.swarm.vehicles - 1).min(MAX_SEPARATION_SLOTS));
            }
            ExpertKind::Nmpc(settings)
        }
        pid => pid,
    }
}

/// One controller of `kind` for a vehicle with `params`; an NMPC keeps its plans out of
/// `scene` (with obstacle rows iff `scene` is Some).
fn build(kind: &ExpertKind, params: QuadParams, scene: Option<Scene>) -> Result<Ctrl> {
    Ok(match kind {
        ExpertKind::Nmpc(settings) => Ctrl::Nmpc(Box::new(
            match scene {
                Some(s) => Nmpc::with_scene((**settings).clone(), params, s),
                None => Nmpc::new((**settings).clone(), params),
            }
            .map_err(nmpc_err)?,
        )),
        ExpertKind::Pid(gains) => Ctrl::Pid(Box::new(Pid::new(params, *gains)?)),
    })
}

/// The scene env `i`'s NMPC is built with: None for an env without obstacles (an empty one with
/// several vehicles per world), else the env's scene (an empty one before its first reset).
fn scene_of(env: &BatchEnv, i: usize) -> Option<Scene> {
    if env.config().obstacles.scene == SceneSource::None {
        // Several vehicles per world: obstacle rows for the neighbours' spheres.
        return env.config().swarm.is_multi().then(Scene::default);
    }
    Some(env.scene(i).ok().flatten().cloned().unwrap_or_default())
}

impl Expert {
    /// One controller per env of `env`. NMPC settings get the env's `dt` and the input bounds its
    /// actions reach ([`EnvConfig::input_bounds`](crate::EnvConfig::input_bounds)).
    pub fn new(kind: ExpertKind, env: &BatchEnv) -> Result<Self> {
        let kind = adapted(kind, env);
        let params = env.config().params;
        let controllers = (0..env.num_envs())
            .map(|i| build(&kind, params, scene_of(env, i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self::with_controllers(controllers, None))
    }

    /// An expert whose controller of each env uses that env's true parameters (after domain
    /// randomisation) instead of the nominal ones, and an NMPC also the true external force
    /// of the coming step (the step disturbance, wind and gusts: [`BatchEnv::disturbance_force`])
    /// instead of its estimate: a privileged expert for imitation under domain randomisation
    /// and disturbances. Each controller is rebuilt with its env's parameters at the start of
    /// every episode.
    pub fn with_true_params(kind: ExpertKind, env: &BatchEnv) -> Result<Self> {
        let kind = adapted(kind, env);
        let controllers = (0..env.num_envs())
            .map(|i| build(&kind, env.params(i)?, scene_of(env, i)))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self::with_controllers(controllers, Some(kind)))
    }

    fn with_controllers(controllers: Vec<Ctrl>, true_params: Option<ExpertKind>) -> Self {
        let n = controllers.len();
        Self {
            plans: Plans::new(n, horizon_of(&controllers)),
            controllers,
            true_params,
            episodes: vec![0; n],
            inputs: vec![0.0; n * NA],
            actions: vec![0.0; n * NA],
            statuses: vec![SolveStatus::Converged; n],
        }
    }

    /// True if the controllers use each env's true parameters ([`Expert::with_true_params`]).
    pub fn uses_true_params(&self) -> bool {
        self.true_params.is_some()
    }

    /// Solve every env's OCP at its current state (in parallel) and return the actions `[n, 4]`
    /// in the env's action space. The rotor inputs are in [`Expert::inputs`].
    pub fn actions(&mut self, env: &BatchEnv) -> Result<&[f32]> {
        self.solve_until(env, &|| false)?;
        Ok(&self.actions)
    }

    /// [`Expert::actions`], polling `stop` before each env's solve: once it returns `true`, the
    /// envs not solved yet are skipped and the call returns `Ok(None)`. The controllers of the
    /// envs already solved have moved on (warm starts, estimators) while the others have not:
    /// drop a stopped expert rather than query it again.
    pub fn actions_until(
        &mut self,
        env: &BatchEnv,
        stop: &(dyn Fn() -> bool + Sync),
    ) -> Result<Option<&[f32]>> {
        let finished = self.solve_until(env, stop)?;
        Ok(finished.then_some(&self.actions))
    }

    /// The solves of [`Expert::actions_until`]; `false` if stopped.
    fn solve_until(&mut self, env: &BatchEnv, stop: &(dyn Fn() -> bool + Sync)) -> Result<bool> {
        let n = env.num_envs();
        if n != self.controllers.len() {
            return Err(EnvError::Shape {
                name: "env",
                expected: format!("{} envs", self.controllers.len()),
                got: format!("{n} envs"),
            });
        }
        if !env.is_ready() {
            return Err(EnvError::State("expert queried before reset()"));
        }
        let states = env.states();
        let times = env.times();
        let applied = env.inputs();
        let steps = env.step_counts();
        let true_params = &self.true_params;
        let plans = &self.plans;
        let swarm = &env.config().swarm;
        let (m, radius) = (swarm.vehicles, swarm.radius);
        let stopped = AtomicBool::new(false);
        let work = |(i, ((nmpc, ep), (u, st))): WorkItem<'_>| {
            if stopped.load(Ordering::Relaxed) || stop() {
                stopped.store(true, Ordering::Relaxed);
                return;
            }
            let episode = env.episode(i).unwrap_or(0);
            let fresh = *ep != episode;
            *ep = episode;
            if let (true, Some(kind)) = (fresh, true_params) {
                // Parameters are valid (the env drew them), so the build cannot fail; if it
                // did, the previous controller stays.
                if let Some(c) = env
                    .params(i)
                    .ok()
                    .and_then(|p| build(kind, p, scene_of(env, i)).ok())
                {
                    *nmpc = c;
                }
            }
            let x = State::from_column_slice(&states[i * NX..(i + 1) * NX]);
            let t = env.phase(i).unwrap_or(0.0) + times[i];
            // (`i` is in range: the envs are counted above.)
            let reference = env.episode_reference(i).unwrap_or(env.reference());
            match nmpc {
                Ctrl::Nmpc(nmpc) => {
                    if fresh {
                        nmpc.reset();
                        // A new episode may have a new scene (a controller built with one
                        // takes it; one without has no obstacle rows and no scene to set).
                        if let (Some(scene), true) = (scene_of(env, i), nmpc.scene().is_some()) {
                            if nmpc.scene() != Some(&scene) {
                                let _ = nmpc.set_scene(scene);
                            }
                        }
                    } else if steps[i] > 0 {
                        let ua = Input::from_column_slice(&applied[i * NA..(i + 1) * NA]);
                        nmpc.set_applied_input(&ua);
                    }
                    if m > 1 && nmpc.scene().is_some() {
                        separate(nmpc, env, plans, i, m, radius);
                    }
                    if true_params.is_some() {
                        // Privileged: the force of the coming step, not an estimate of it.
                        let f = env.disturbance_force(i).unwrap_or([0.0; 3]);
                        nmpc.set_known_disturbance(Some(Wrench::from_force(f.into())));
                    }
                    let sol = nmpc.solve(&x, t, ReferenceWindow::Trajectory(reference));
                    u.copy_from_slice(sol.u.as_slice());
                    *st = sol.status;
                }
                Ctrl::Pid(pid) => {
                    if fresh {
                        Controller::reset(pid.as_mut());
                    }
                    match pid.control(t, &x, reference) {
                        Ok(v) => {
                            u.copy_from_slice(v.as_slice());
                            *st = SolveStatus::Converged;
                        }
                        Err(_) => {
                            u.fill(env.config().hover_input());
                            *st = SolveStatus::NonFiniteData;
                        }
                    }
                }
            }
        };
        if n > 1 {
            self.controllers
                .par_iter_mut()
                .zip(self.episodes.par_iter_mut())
                .zip(
                    self.inputs
                        .par_chunks_mut(NA)
                        .zip(self.statuses.par_iter_mut()),
                )
                .enumerate()
                .for_each(work);
        } else {
            self.controllers
                .iter_mut()
                .zip(self.episodes.iter_mut())
                .zip(self.inputs.chunks_mut(NA).zip(self.statuses.iter_mut()))
                .enumerate()
                .for_each(work);
        }
        if stopped.load(Ordering::Relaxed) {
            return Ok(false);
        }
        if env.config().swarm.is_multi() && self.plans.fits(n) {
            for (j, c) in self.controllers.iter().enumerate() {
                if let Some(sol) = c.last() {
                    self.plans
                        .keep(j, sol, times[j], env.episode(j).unwrap_or(0));
                }
            }
        }
        for (a, u) in self.actions.chunks_mut(NA).zip(self.inputs.chunks(NA)) {
            a.copy_from_slice(&env.input_to_action(&[u[0], u[1], u[2], u[3]]));
        }
        Ok(true)
    }

    /// Number of envs (controllers).
    pub fn num_envs(&self) -> usize {
        self.controllers.len()
    }

    /// The actions `[n, 4]` of the last [`Expert::actions`] call.
    pub fn last_actions(&self) -> &[f32] {
        &self.actions
    }

    /// Rotor inputs `[n, 4]` [rad²/s²] of the last [`Expert::actions`] call.
    pub fn inputs(&self) -> &[f64] {
        &self.inputs
    }

    /// Wall time [s] of each env's NMPC solve in the last [`Expert::actions`] call (`NaN` for
    /// a PID or before the first call).
    pub fn solve_times(&self) -> Vec<f64> {
        self.controllers
            .iter()
            .map(|c| c.last().map_or(f64::NAN, |s| s.solve_time_s))
            .collect()
    }

    /// Solver status per env of the last [`Expert::actions`] call (a PID reports `Converged`, or
    /// `NonFiniteData` when it failed and the hover input was used).
    pub fn statuses(&self) -> &[SolveStatus] {
        &self.statuses
    }
}
