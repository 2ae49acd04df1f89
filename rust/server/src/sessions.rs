//! What the server does with a request, independent of the transport: sessions of batched envs
//! with their experts ([`Sessions`]) and NMPC labelling ([`label`]). A request is processed in
//! two phases — [`Sessions::process`] performs it and returns a [`Plan`] (status, layout and
//! what to write), [`Sessions::write`] fills the response payload — so the transport can loan
//! a shared-memory sample of exactly the right size and have the rows written straight into it.

use std::collections::{BTreeMap, HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use quadnmpc_env::{BatchEnv, EnvConfig, EnvError, Expert, ExpertKind, NA};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::pid::PidGains;
use serde_json::{json, Value};

use crate::plan::{bad, Content, Failure, Plan, Result};
use crate::protocol::{
    self, flags, response_flags, Call, ExpertId, Layout, Op, RequestHeader, Section, SessionInfo,
    Status, StreamInfo, REQUEST_HEADER_LEN, RESPONSE_HEADER_LEN,
};
use crate::rollout::{Command, StreamSpec};

pub use crate::names::Limits;

/// The expert of a wire code, built.
fn expert_kind(code: u64) -> Result<ExpertKind> {
    Ok(match ExpertId::from_code(code) {
        Some(ExpertId::Paper) => ExpertKind::Nmpc(Box::new(NmpcSettings::paper())),
        Some(ExpertId::Tuned) => ExpertKind::Nmpc(Box::new(NmpcSettings::tuned())),
        Some(ExpertId::Pid) => ExpertKind::Pid(PidGains::default()),
        None => {
            return Err(Failure::new(
                Status::InvalidParameter,
                format!("unknown expert code {code}"),
            ))
        }
    })
}

/// One open session: a batch of envs, owned by one client, with its experts.
struct Session {
    owner: u128,
    env: BatchEnv,
    experts: BTreeMap<u64, Expert>,
    /// Expert code whose actions the last `Step`/`Expert` computed.
    last_expert: Option<u64>,
}

impl Session {
    fn expert(&mut self, code: u64) -> Result<&[f32]> {
        if !self.experts.contains_key(&code) {
            let e = Expert::new(expert_kind(code)?, &self.env)?;
            self.experts.insert(code, e);
        }
        let e = self.experts.get_mut(&code).expect("inserted above");
        self.last_expert = Some(code);
        Ok(e.actions(&self.env)?)
    }
}

/// Every open session of the server.
pub struct Sessions {
    limits: Limits,
    sessions: HashMap<u64, Session>,
    next_id: u64,
    total_envs: usize,
    /// The rollout thread (absent: streams are refused) and the owner and size of each stream.
    streams: Option<std::sync::mpsc::Sender<Command>>,
    stream_owners: HashMap<u64, (u128, usize, Arc<AtomicBool>)>,
    server_name: String,
}

impl Sessions {
    /// No sessions yet.
    pub fn new(limits: Limits) -> Self {
        Self {
            limits,
            sessions: HashMap::new(),
            next_id: 1,
            total_envs: 0,
            streams: None,
            stream_owners: HashMap::new(),
            server_name: String::new(),
        }
    }

    /// Serve rollout streams of server `name` through the rollout thread behind `tx`.
    pub(crate) fn with_streams(mut self, name: &str, tx: std::sync::mpsc::Sender<Command>) -> Self {
        self.streams = Some(tx);
        self.server_name = name.to_string();
        self
    }

    /// The limits.
    pub fn limits(&self) -> &Limits {
        &self.limits
    }

    /// Open sessions.
    pub fn len(&self) -> usize {
        self.sessions.len()
    }

    /// True if no session is open.
    pub fn is_empty(&self) -> bool {
        self.sessions.is_empty()
    }

    /// Envs of all open sessions.
    pub fn total_envs(&self) -> usize {
        self.total_envs
    }

    /// The clients that own at least one session or stream.
    pub fn owners(&self) -> HashSet<u128> {
        self.sessions
            .values()
            .map(|s| s.owner)
            .chain(self.stream_owners.values().map(|s| s.0))
            .collect()
    }

    /// Close every session and stream of `client`; returns how many were closed.
    pub fn drop_client(&mut self, client: u128) -> usize {
        let ids: Vec<u64> = self
            .sessions
            .iter()
            .filter(|(_, s)| s.owner == client)
            .map(|(&id, _)| id)
            .collect();
        for id in &ids {
            self.remove(*id);
        }
        let streams: Vec<u64> = self
            .stream_owners
            .iter()
            .filter(|(_, s)| s.0 == client)
            .map(|(&id, _)| id)
            .collect();
        for id in &streams {
            self.close_stream(*id);
        }
        ids.len() + streams.len()
    }

    fn close_stream(&mut self, id: u64) {
        if let Some((_, n, closing)) = self.stream_owners.remove(&id) {
            // A stream waiting on a full reader gives up at once.
            closing.store(true, Ordering::Relaxed);
            self.total_envs -= n;
            if let Some(tx) = &self.streams {
                let _ = tx.send(Command::Close(id));
            }
        }
    }

    fn stream_of(&self, h: &RequestHeader) -> Result<u64> {
        match self.stream_owners.get(&h.arg) {
            Some((owner, ..)) if *owner == h.client_id() => Ok(h.arg),
            _ => Err(Failure::new(
                Status::UnknownSession,
                format!("no stream {} is open for this client", h.arg),
            )),
        }
    }

    fn remove(&mut self, id: u64) {
        if let Some(s) = self.sessions.remove(&id) {
            self.total_envs -= s.env.num_envs();
        }
    }

    fn session(&mut self, h: &RequestHeader) -> Result<&mut Session> {
        match self.sessions.get_mut(&h.session) {
            Some(s) if s.owner == h.client_id() => Ok(s),
            _ => Err(Failure::new(
                Status::UnknownSession,
                format!("no session {} is open for this client", h.session),
            )),
        }
    }

    /// Perform the request in `payload` (any bytes) and plan its response. Never panics on bad
    /// input: a malformed request gets an error plan and changes nothing.
    pub fn process(&mut self, payload: &[u8], info: &Value) -> Plan {
        let h = match protocol::request_header(payload) {
            Ok(h) => h,
            Err(e) => return Plan::error(None, bad(e.to_string())),
        };
        let body = &payload[REQUEST_HEADER_LEN..];
        if h.body_len != body.len() as u64 {
            return Plan::error(
                Some(&h),
                bad(format!(
                    "body_len {} does not match the {} bytes after the header",
                    h.body_len,
                    body.len()
                )),
            );
        }
        let plan = match Op::from_code(h.op) {
            None => Err(bad(format!("unknown op {}", h.op))),
            Some(op) => self.dispatch(op, &h, body, info),
        };
        let plan = match plan {
            Ok(p) => p,
            Err(f) => Plan::error(Some(&h), f),
        };
        if plan.len() > self.limits.max_payload_bytes {
            return Plan::error(
                Some(&h),
                Failure::new(
                    Status::Limit,
                    format!(
                        "the response would be {} bytes, above the server's max_payload_bytes {}",
                        plan.len(),
                        self.limits.max_payload_bytes
                    ),
                ),
            );
        }
        plan
    }

    fn dispatch(&mut self, op: Op, h: &RequestHeader, body: &[u8], info: &Value) -> Result<Plan> {
        match op {
            Op::Ping => {
                let mut v = info.clone();
                v["sessions"] = json!(self.sessions.len());
                v["envs"] = json!(self.total_envs);
                Ok(Plan::body(Some(h), v.to_string().into_bytes()))
            }
            Op::Open => self.open(h, body),
            Op::Close => {
                self.session(h)?;
                self.remove(h.session);
                Ok(Plan::body(Some(h), Vec::new()))
            }
            Op::Reset => self.reset(h, body),
            Op::Step => self.step(h, body),
            Op::Expert => self.expert(h),
            Op::Call => self.call(h, body),
            Op::Label => {
                let r = crate::label::label(h, body, &self.limits)?;
                Ok(r.plan(h))
            }
            Op::StreamOpen => self.open_stream(h, body),
            Op::StreamStart => {
                let id = self.stream_of(h)?;
                if let Some(tx) = &self.streams {
                    let _ = tx.send(Command::Start(id));
                }
                Ok(Plan::body(Some(h), Vec::new()))
            }
            Op::StreamClose => {
                let id = self.stream_of(h)?;
                self.close_stream(id);
                Ok(Plan::body(Some(h), Vec::new()))
            }
        }
    }

    fn open_stream(&mut self, h: &RequestHeader, body: &[u8]) -> Result<Plan> {
        let tx = self.streams.clone().ok_or_else(|| {
            Failure::new(
                Status::BadRequest,
                "this service does not run rollout streams",
            )
        })?;
        let n = h.count as usize;
        self.check_envs(h, n)?;
        let mut spec: StreamSpec = serde_json::from_slice(body).map_err(|e| {
            Failure::new(
                Status::InvalidParameter,
                format!("invalid stream spec: {e}"),
            )
        })?;
        if spec.chunk_steps == 0 || spec.chunk_steps > 1 << 16 {
            return Err(Failure::new(
                Status::InvalidParameter,
                format!("chunk_steps must be in 1..=65536, got {}", spec.chunk_steps),
            ));
        }
        if spec.max_chunks == Some(0) {
            return Err(Failure::new(
                Status::InvalidParameter,
                "max_chunks must be at least 1 (or None: until closed)",
            ));
        }
        if !(spec.noise.is_finite() && spec.noise >= 0.0) {
            return Err(Failure::new(
                Status::InvalidParameter,
                format!("noise must be finite and >= 0, got {}", spec.noise),
            ));
        }
        spec.config.autoreset = quadnmpc_env::AutoresetMode::SameStep;
        let mut env = BatchEnv::new(spec.config.clone(), n)?;
        let layout = crate::rollout::chunk_layout(n, env.obs_dim(), spec.chunk_steps);
        if layout.len > self.limits.max_payload_bytes {
            return Err(Failure::new(
                Status::Limit,
                format!(
                    "a chunk of {} steps of {n} envs is {} bytes, above the server's \
                     max_payload_bytes {}",
                    spec.chunk_steps, layout.len, self.limits.max_payload_bytes
                ),
            ));
        }
        for i in 0..n {
            env.seed_env(i, spec.seed.wrapping_add(i as u64))?;
        }
        env.reset(None)?;
        let expert = Expert::new(expert_kind(h.arg)?, &env)?;
        let id = self.next_id;
        self.next_id += 1;
        let (reply_tx, reply_rx) = std::sync::mpsc::channel();
        let closing = Arc::new(AtomicBool::new(false));
        let obs_dim = env.obs_dim();
        let steps = spec.chunk_steps;
        tx.send(Command::Open {
            id,
            env: Box::new(env),
            expert: Box::new(expert),
            spec: Box::new(spec),
            closing: closing.clone(),
            reply: reply_tx,
        })
        .map_err(|_| Failure::new(Status::Internal, "the rollout thread is gone"))?;
        match reply_rx.recv_timeout(std::time::Duration::from_secs(10)) {
            Ok(Ok(())) => {}
            Ok(Err(e)) => return Err(Failure::new(Status::Internal, e)),
            Err(_) => {
                return Err(Failure::new(
                    Status::Internal,
                    "the rollout thread did not answer",
                ))
            }
        }
        self.stream_owners.insert(id, (h.client_id(), n, closing));
        self.total_envs += n;
        let (service, event) = crate::rollout::stream_names(&self.server_name, id);
        let reply = StreamInfo {
            stream: id,
            service,
            event,
            num_envs: n,
            obs_dim,
            chunk_steps: steps,
            chunk_bytes: layout.len,
        };
        let mut p = Plan::body(Some(h), json!(reply).to_string().into_bytes());
        p.header.count = n as u32;
        p.header.obs_dim = obs_dim as u32;
        Ok(p)
    }

    /// Refuse `n` more envs for this client if a limit would be exceeded.
    fn check_envs(&self, h: &RequestHeader, n: usize) -> Result<()> {
        let owned = self
            .sessions
            .values()
            .filter(|s| s.owner == h.client_id())
            .count()
            + self
                .stream_owners
                .values()
                .filter(|s| s.0 == h.client_id())
                .count();
        if owned >= self.limits.max_sessions_per_client {
            return Err(Failure::new(
                Status::Limit,
                format!(
                    "this client has {owned} sessions and streams open, the server's \
                     max_sessions_per_client"
                ),
            ));
        }
        if n == 0 {
            return Err(Failure::new(
                Status::InvalidParameter,
                "num_envs must be at least 1",
            ));
        }
        if n > self.limits.max_envs_per_session {
            return Err(Failure::new(
                Status::Limit,
                format!(
                    "num_envs {n} is above the server's max_envs_per_session {}",
                    self.limits.max_envs_per_session
                ),
            ));
        }
        if self.total_envs + n > self.limits.max_total_envs {
            return Err(Failure::new(
                Status::Limit,
                format!(
                    "{n} more envs would exceed the server's max_total_envs {} ({} in use)",
                    self.limits.max_total_envs, self.total_envs
                ),
            ));
        }
        Ok(())
    }

    fn open(&mut self, h: &RequestHeader, body: &[u8]) -> Result<Plan> {
        let n = h.count as usize;
        self.check_envs(h, n)?;
        let payload = Layout::step(n, 12 + 3 * 64, true, true).len;
        if payload > self.limits.max_payload_bytes {
            return Err(Failure::new(
                Status::Limit,
                format!(
                    "{n} envs need responses of up to {payload} bytes, above the server's \
                     max_payload_bytes {}",
                    self.limits.max_payload_bytes
                ),
            ));
        }
        let cfg: EnvConfig = serde_json::from_slice(body).map_err(|e| {
            Failure::new(Status::InvalidParameter, format!("invalid env config: {e}"))
        })?;
        let env = BatchEnv::new(cfg, n)?;
        let reply = json!(SessionInfo {
            config: env.config().clone(),
            hover_input: env.action_to_input(&[0.0; 4]),
            obs_dim: env.obs_dim(),
        });
        let id = self.next_id;
        self.next_id += 1;
        let d = env.obs_dim();
        self.total_envs += n;
        self.sessions.insert(
            id,
            Session {
                owner: h.client_id(),
                env,
                experts: BTreeMap::new(),
                last_expert: None,
            },
        );
        let mut p = Plan::body(Some(h), reply.to_string().into_bytes());
        p.header.session = id;
        p.header.count = n as u32;
        p.header.obs_dim = d as u32;
        Ok(p)
    }

    fn step_plan(
        &mut self,
        h: &RequestHeader,
        expert: Option<u64>,
        pending: Option<Vec<f32>>,
        body: Vec<u8>,
    ) -> Result<Plan> {
        let s = self.session(h)?;
        let n = s.env.num_envs();
        let d = s.env.obs_dim();
        let terminal = s.env.terminal().is_some();
        let mut layout = Layout::step(n, d, terminal, expert.is_some());
        layout.add(Section::BODY, body.len());
        let mut p = Plan::with(
            Some(h),
            layout,
            Content::Step {
                session: h.session,
                terminal,
                expert,
                pending,
                body,
            },
        );
        p.header.count = n as u32;
        p.header.obs_dim = d as u32;
        p.header.flags = response_flags::CURRENT
            | if terminal {
                response_flags::TERMINAL
            } else {
                0
            }
            | if expert.is_some() {
                response_flags::EXPERT
            } else {
                0
            };
        p.header.expert = expert.map_or(0, |c| c as u32 + 1);
        Ok(p)
    }

    fn reset(&mut self, h: &RequestHeader, body: &[u8]) -> Result<Plan> {
        let s = self.session(h)?;
        let n = s.env.num_envs();
        let (mask, rest) = if h.flags & flags::MASK != 0 {
            let m = body.get(..n).ok_or_else(|| {
                Failure::new(Status::Shape, format!("reset mask must have {n} bytes"))
            })?;
            let m: Vec<bool> = m
                .iter()
                .map(|&b| match b {
                    0 => Ok(false),
                    1 => Ok(true),
                    _ => Err(Failure::new(
                        Status::Shape,
                        "reset mask bytes must be 0 or 1",
                    )),
                })
                .collect::<Result<_>>()?;
            (Some(m), &body[protocol::aligned(n).min(body.len())..])
        } else {
            (None, body)
        };
        let pairs = h.arg as usize;
        if rest.len() != pairs.saturating_mul(16) {
            return Err(Failure::new(
                Status::Shape,
                format!(
                    "{pairs} (env, seed) pairs need {} bytes, got {}",
                    pairs * 16,
                    rest.len()
                ),
            ));
        }
        let seeds: Vec<u64> = bytemuck::pod_collect_to_vec(rest);
        if let Some(p) = seeds.chunks_exact(2).find(|p| p[0] as usize >= n) {
            return Err(Failure::new(
                Status::IndexOutOfRange,
                format!("env index {} out of range for {n} envs", p[0]),
            ));
        }
        for p in seeds.chunks_exact(2) {
            s.env.seed_env(p[0] as usize, p[1])?;
        }
        s.env.reset(mask.as_deref())?;
        self.step_plan(h, None, None, Vec::new())
    }

    fn step(&mut self, h: &RequestHeader, body: &[u8]) -> Result<Plan> {
        let expert = (h.flags & flags::EXPERT != 0).then_some(h.arg);
        let s = self.session(h)?;
        let n = s.env.num_envs();
        if body.len() != n * NA * 4 {
            return Err(Failure::new(
                Status::Shape,
                format!(
                    "actions must be ({n}, 4) float32 ({} bytes), got {} bytes",
                    n * NA * 4,
                    body.len()
                ),
            ));
        }
        if let Some(code) = expert {
            expert_kind(code)?;
        }
        let actions: Vec<f32> = bytemuck::pod_collect_to_vec(body);
        if let Some(code) = expert {
            s.env.step(&actions)?;
            s.expert(code)?;
            return self.step_plan(h, expert, None, Vec::new());
        }
        s.env.check_step(&actions)?;
        self.step_plan(h, None, Some(actions), Vec::new())
    }

    fn expert(&mut self, h: &RequestHeader) -> Result<Plan> {
        let s = self.session(h)?;
        if h.flags & flags::LAST == 0 {
            s.expert(h.arg)?;
        } else if !s.experts.contains_key(&h.arg) {
            let name = ExpertId::from_code(h.arg).map_or("?", ExpertId::name);
            return Err(Failure::new(
                Status::State,
                format!("expert `{name}` has not been queried yet: call expert_actions(\"{name}\") first"),
            ));
        }
        let inputs: Vec<u8> = bytemuck::cast_slice(s.experts[&h.arg].inputs()).to_vec();
        let n = s.env.num_envs();
        let mut layout = Layout::default();
        layout.add(Section::EXPERT, n * NA * 4);
        layout.add(Section::BODY, inputs.len());
        let mut p = Plan::with(
            Some(h),
            layout,
            Content::Step {
                session: h.session,
                terminal: false,
                expert: Some(h.arg),
                pending: None,
                body: inputs,
            },
        );
        p.header.count = n as u32;
        p.header.obs_dim = s.env.obs_dim() as u32;
        p.header.flags = response_flags::EXPERT;
        p.header.expert = h.arg as u32 + 1;
        Ok(p)
    }

    fn call(&mut self, h: &RequestHeader, body: &[u8]) -> Result<Plan> {
        let call: Call = serde_json::from_slice(body).map_err(|e| {
            Failure::new(
                Status::InvalidParameter,
                format!("a call must be JSON {{\"method\", \"args\"}} of a known method: {e}"),
            )
        })?;
        let s = self.session(h)?;
        let out = match call {
            Call::Params { i } => json!(s.env.params(i)?),
            Call::Phase { i } => json!(s.env.phase(i)?),
            Call::DisturbanceForces => {
                let f: std::result::Result<Vec<[f64; 3]>, EnvError> = (0..s.env.num_envs())
                    .map(|i| s.env.disturbance_force(i))
                    .collect();
                json!(f?)
            }
            Call::SetState { i, state } => {
                s.env.set_state(i, &state)?;
                Value::Null
            }
            Call::SetAutoreset { mode } => {
                s.env.set_autoreset(mode)?;
                Value::Null
            }
            Call::SetMaxEpisodeSteps { steps } => {
                s.env.set_max_episode_steps(steps)?;
                Value::Null
            }
        };
        let body = out.to_string().into_bytes();
        if s.env.is_ready() {
            self.step_plan(h, None, None, body)
        } else {
            Ok(Plan::body(Some(h), body))
        }
    }

    /// The error plan of a request this service does not serve.
    pub fn refuse(&self, payload: &[u8], why: &str) -> Plan {
        Self::failure(payload, Status::BadRequest, why)
    }

    /// An error plan answering the request in `payload` with `status` and `message`.
    pub fn failure(payload: &[u8], status: Status, message: &str) -> Plan {
        let h = protocol::request_header(payload).ok();
        Plan::error(h.as_ref(), Failure::new(status, message))
    }

    /// Write the response of `plan` into `out` (exactly `plan.len()` bytes); a planned step
    /// ([`Content::Step`] with `pending` actions, checked by [`Sessions::process`]) is taken here.
    pub fn write(&mut self, plan: &Plan, out: &mut [u8]) {
        out[..RESPONSE_HEADER_LEN].copy_from_slice(bytemuck::bytes_of(&plan.header));
        let l = &plan.layout;
        match &plan.content {
            Content::Body(b) => out[l.range(Section::BODY)].copy_from_slice(b),
            Content::Step {
                session,
                terminal,
                expert,
                pending,
                body,
            } => {
                if let Some(s) = self.sessions.get_mut(session) {
                    let fused = pending
                        .as_ref()
                        .is_some_and(|a| step_in_place(&mut s.env, a, *terminal, out, l));
                    if !fused {
                        if let Some(a) = pending {
                            // Sections that cannot be cast: step, then copy the rows. The actions
                            // were checked in `process`, so this cannot fail.
                            let _ = s.env.step(a);
                        }
                        if plan.header.flags & response_flags::CURRENT != 0 {
                            protocol::write_step_rows(out, l, 0, &s.env.current().view());
                        }
                        if let Some(t) = s.env.terminal().filter(|_| *terminal) {
                            protocol::write_step_rows(out, l, 1, &t.view());
                        }
                    }
                    if let Some(e) = expert.and_then(|c| s.experts.get(&c)) {
                        out[l.range(Section::EXPERT)]
                            .copy_from_slice(bytemuck::cast_slice(e.last_actions()));
                    }
                }
                out[l.range(Section::BODY)].copy_from_slice(body);
            }
            Content::Label(r) => r.write(out, l),
        }
    }
}

/// Step `env` with checked `actions` straight into the step sections of `out` (the rows are
/// written once, by the thread that steps each env); false, with nothing changed, if the
/// sections cannot be cast to the rows' types.
fn step_in_place(
    env: &mut BatchEnv,
    actions: &[f32],
    terminal: bool,
    out: &mut [u8],
    l: &Layout,
) -> bool {
    let blocks = if terminal { 2 } else { 1 };
    let Some(rows) = protocol::step_rows_mut(out, l, blocks) else {
        return false;
    };
    let mut rows = rows.into_iter();
    rows.next()
        .is_some_and(|cur| env.step_into(actions, cur, rows.next()).is_ok())
}
