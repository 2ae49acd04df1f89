//! The iceoryx2 side of the server: services, wait loops, dead-client reclamation, cleanup.
//!
//! Services of a server named `NAME` (all iceoryx2 `ipc` services of the current user):
//!
//! * `quadnmpc/NAME/step` — request–response `[u8] → [u8]`, one server port; clients notify
//!   `quadnmpc/NAME/step/ready` (event) after sending a request;
//! * `quadnmpc/NAME/label` — the same for labels, with `quadnmpc/NAME/label/ready`;
//! * `quadnmpc/NAME/client/ID` — an event service each client creates; the server notifies it
//!   after sending that client a response.
//!
//! Each service loop blocks in a [`WaitSet`] (no busy loop when idle); after a request it keeps
//! polling for [`ServerConfig::spin`] before it blocks again, which saves the wake-up latency of
//! back-to-back requests.

use std::collections::{HashMap, HashSet};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use serde_json::{json, Value};

type Listener = iceoryx2::port::listener::Listener<ipc::Service>;

use crate::names::Limits;
use crate::plan::Plan;
use crate::protocol::{Status, PROTOCOL_VERSION};
use crate::sessions::Sessions;

pub use crate::names::{check_name, Names, DEFAULT_NAME, MAX_ACTIVE_REQUESTS, TICK};
use crate::names::{quiet_log, rr_builder};

/// What the server is asked to do.
#[derive(Debug, Clone)]
pub struct ServerConfig {
    /// Server name (letters, digits, `-`, `_`, `.`): part of every service name.
    pub name: String,
    /// Threads of the label pool (0: the number of cores).
    pub threads: usize,
    /// Limits of clients, sessions, envs and payloads.
    pub limits: Limits,
    /// How long a service loop keeps polling after a request before it blocks. Default 400 µs:
    /// long enough to cover a Python client's own work between two steps of a large batch (at
    /// 50 µs the server fell asleep between steps and `ShmVectorEnv` reached 0.71–0.72 of
    /// in-process at 1024–4096 envs, at 400 µs 0.81–0.98); a client slower than that between
    /// requests costs the server at most this much CPU per request.
    pub spin: Duration,
}

impl Default for ServerConfig {
    fn default() -> Self {
        Self {
            name: DEFAULT_NAME.into(),
            threads: 0,
            limits: Limits::default(),
            spin: Duration::from_micros(400),
        }
    }
}

/// A server failure (setting up services, or iceoryx2 refusing to run).
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// Bad name or setting.
    #[error("invalid server setting: {0}")]
    Invalid(String),
    /// An iceoryx2 call failed.
    #[error("{0}")]
    Ipc(String),
    /// A server of that name is already running.
    #[error("a quadnmpc server named `{0}` is already running for this user")]
    Running(String),
}

fn ipc<E: core::fmt::Debug>(what: &str) -> impl FnOnce(E) -> ServeError + '_ {
    move |e| ServeError::Ipc(format!("{what}: {e:?}"))
}

fn service_name(s: &str) -> Result<ServiceName, ServeError> {
    ServiceName::new(s).map_err(ipc("service name"))
}

/// One request–response service served by one thread.
struct Endpoint {
    node: Node<ipc::Service>,
    server: iceoryx2::port::server::Server<ipc::Service, [u8], (), [u8], ()>,
    _ready: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    notifiers: HashMap<u128, Notifier<ipc::Service>>,
    names: Names,
    spin: Duration,
    info: Value,
}

impl Endpoint {
    /// The endpoint and the listener of its request event (kept apart: the wait set borrows it).
    fn new(cfg: &ServerConfig, rr: &str, ready: &str) -> Result<(Self, Listener), ServeError> {
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(ipc("node"))?;
        let max_clients = cfg.limits.max_clients;
        // Open or create: a client of a killed server may still hold the service open; the
        // dead server's port was removed by `cleanup_dead`, and `max_servers(1)` refuses a second
        // live server.
        let svc = rr_builder(&node, &service_name(rr)?, max_clients)
            .open_or_create()
            .map_err(|e| {
                ServeError::Ipc(format!(
                    "service {rr}: {e:?} (a stale service of another version or other limits: \
                     stop its clients or run `quadnmpc serve --cleanup`)"
                ))
            })?;
        let server = svc
            .server_builder()
            .initial_max_slice_len(1 << 16)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| match format!("{e:?}") {
                s if s.contains("ExceedsMaxSupported") => ServeError::Running(cfg.name.clone()),
                s => ServeError::Ipc(format!("server port: {s}")),
            })?;
        let ready = node
            .service_builder(&service_name(ready)?)
            .event()
            .max_notifiers(max_clients + 2)
            .max_listeners(2)
            .max_nodes(max_clients + 2)
            .open_or_create()
            .map_err(ipc("ready event"))?;
        let listener = ready.listener_builder().create().map_err(ipc("listener"))?;
        let info = json!({
            "protocol": PROTOCOL_VERSION,
            "version": env!("CARGO_PKG_VERSION"),
            "name": cfg.name,
            "limits": cfg.limits,
            "node": format!("{:032x}", node.id().value()),
            "pid": std::process::id(),
            "max_active_requests": MAX_ACTIVE_REQUESTS,
        });
        let endpoint = Self {
            node,
            server,
            _ready: ready,
            notifiers: HashMap::new(),
            names: Names::new(&cfg.name),
            spin: cfg.spin,
            info,
        };
        Ok((endpoint, listener))
    }

    /// Serve every waiting request with `handler`; then poll for `spin` before returning.
    ///
    /// Also returns, once it has served for [`TICK`], at the first moment the queue is empty,
    /// even if requests keep coming: a client that steps without pause would otherwise keep the
    /// wait set from its tick, and dead clients' sessions (and the stop flag) would wait for that
    /// client to pause. Only an empty queue makes this safe: the requests whose notifications the
    /// `try_wait` below consumed have all been served by then, and any later request has its
    /// notification pending, so the wait set comes straight back here.
    fn drain(&mut self, listener: &Listener, handler: &mut dyn Handler) {
        let _ = listener.try_wait(|_| {});
        let started = Instant::now();
        let mut idle_since = started;
        loop {
            match self.server.receive() {
                Ok(Some(req)) => {
                    let payload = req.payload();
                    let client = crate::protocol::request_header(payload)
                        .map(|h| h.client_id())
                        .ok();
                    let mut plan = handler.process(payload, &self.info);
                    let mut out = req.loan_slice(plan.len());
                    if let Err(e) = &out {
                        // Answer with a short error rather than leave the client to time out.
                        plan = Sessions::failure(
                            payload,
                            Status::OutOfMemory,
                            &format!(
                                "the server cannot loan a response of {} bytes: {e:?}",
                                plan.len()
                            ),
                        );
                        out = req.loan_slice(plan.len());
                    }
                    if let Ok(mut out) = out {
                        handler.write(&plan, out.payload_mut());
                        if out.send().is_ok() {
                            if let Some(id) = client {
                                self.notify(id);
                            }
                        }
                    }
                    idle_since = Instant::now();
                }
                Ok(None) => {
                    if idle_since.elapsed() >= self.spin || started.elapsed() >= TICK {
                        return;
                    }
                    std::hint::spin_loop();
                }
                Err(_) => return,
            }
        }
    }

    /// Wake client `id` (its response event), opening its notifier on first use.
    fn notify(&mut self, id: u128) {
        if !self.notifiers.contains_key(&id) {
            let Ok(name) = service_name(&self.names.client(id)) else {
                return;
            };
            let Ok(svc) = self.node.service_builder(&name).event().open() else {
                return;
            };
            let Ok(n) = svc.notifier_builder().create() else {
                return;
            };
            self.notifiers.insert(id, n);
        }
        if let Some(n) = self.notifiers.get(&id) {
            let r = n.notify();
            if r.is_err() {
                self.notifiers.remove(&id);
            }
        }
    }

    /// Drop notifiers of clients that are not alive any more.
    fn forget(&mut self, alive: &HashSet<u128>) {
        self.notifiers.retain(|id, _| alive.contains(id));
    }
}

/// What serves the requests of one service.
trait Handler {
    /// Perform a request and plan its response.
    fn process(&mut self, payload: &[u8], info: &Value) -> Plan;
    /// Write a planned response.
    fn write(&mut self, plan: &Plan, out: &mut [u8]);
}

impl Handler for Sessions {
    fn process(&mut self, payload: &[u8], info: &Value) -> Plan {
        Sessions::process(self, payload, info)
    }

    fn write(&mut self, plan: &Plan, out: &mut [u8]) {
        Sessions::write(self, plan, out);
    }
}

/// The label service: ping and label requests, solved on the label pool; no sessions.
struct Labeller<'a> {
    sessions: Sessions,
    pool: &'a rayon::ThreadPool,
}

impl Handler for Labeller<'_> {
    fn process(&mut self, payload: &[u8], info: &Value) -> Plan {
        use crate::protocol::Op;
        let op = crate::protocol::request_header(payload).map(|h| Op::from_code(h.op));
        match op {
            Ok(Some(Op::Label | Op::Ping)) | Err(_) => {
                let s = &mut self.sessions;
                self.pool.install(|| s.process(payload, info))
            }
            Ok(_) => self.sessions.refuse(
                payload,
                "the label service serves only label and ping requests",
            ),
        }
    }

    fn write(&mut self, plan: &Plan, out: &mut [u8]) {
        self.sessions.write(plan, out);
    }
}

/// The ids of every live iceoryx2 node of this user; removes the stale resources of dead ones.
fn alive_nodes(node: &Node<ipc::Service>) -> HashSet<u128> {
    let mut alive = HashSet::new();
    let mut dead = false;
    let _ = Node::<ipc::Service>::list(node.config(), |state| {
        match state {
            NodeState::Alive(v) => {
                alive.insert(v.id().value());
            }
            NodeState::Dead(_) => dead = true,
            // Not ours to judge: keep their sessions.
            NodeState::Inaccessible(id) | NodeState::Undefined(id) => {
                alive.insert(id.value());
            }
        }
        CallbackProgression::Continue
    });
    if dead {
        let _ = node.try_cleanup_dead_nodes();
    }
    alive
}

/// Run the server until `stop` is set or the process gets SIGINT/SIGTERM. Blocks; call it from
/// a thread (or the CLI). `ready` is called once every service is up.
pub fn serve(
    cfg: &ServerConfig,
    stop: Arc<AtomicBool>,
    ready: impl FnOnce(),
) -> Result<(), ServeError> {
    quiet_log();
    check_name(&cfg.name).map_err(ServeError::Invalid)?;
    if cfg.limits.max_clients == 0 {
        return Err(ServeError::Invalid("max_clients must be at least 1".into()));
    }
    let names = Names::new(&cfg.name);
    // A server of this name that was killed leaves its services behind: clear them first.
    cleanup_dead();
    let (mut step, step_listener) = Endpoint::new(cfg, &names.step, &names.step_ready)?;
    let threads = if cfg.threads == 0 {
        std::thread::available_parallelism().map_or(1, |n| n.get())
    } else {
        cfg.threads
    };
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .thread_name(|i| format!("quadnmpc-label-{i}"))
        .build()
        .map_err(|e| ServeError::Invalid(format!("label thread pool: {e}")))?;
    let limits = cfg.limits;
    let signals = Arc::new(AtomicBool::new(false));
    std::thread::scope(|scope| -> Result<(), ServeError> {
        let label_stop = stop.clone();
        let label_signals = signals.clone();
        let (up_tx, up_rx) = std::sync::mpsc::channel();
        let label_thread = scope.spawn(move || {
            // iceoryx2 `ipc` ports are not `Send`: the label endpoint lives on its thread.
            let (mut label, listener) = match Endpoint::new(cfg, &names.label, &names.label_ready) {
                Ok(l) => {
                    let _ = up_tx.send(Ok(()));
                    l
                }
                Err(e) => {
                    let _ = up_tx.send(Err(e));
                    return Ok(());
                }
            };
            let ws = WaitSetBuilder::new()
                .signal_handling_mode(SignalHandlingMode::Disabled)
                .create::<ipc::Service>()
                .map_err(ipc("waitset"))?;
            let listener_guard = ws.attach_notification(&listener).map_err(ipc("attach"))?;
            let tick = ws.attach_interval(TICK).map_err(ipc("attach"))?;
            let mut labeller = Labeller {
                sessions: Sessions::new(limits),
                pool: &pool,
            };
            let run = ws.wait_and_process(|id| {
                if id.has_event_from(&tick) {
                    if label_stop.load(Ordering::Relaxed) || label_signals.load(Ordering::Relaxed) {
                        return CallbackProgression::Stop;
                    }
                    if !label.notifiers.is_empty() {
                        let alive = alive_nodes(&label.node);
                        label.forget(&alive);
                    }
                }
                if id.has_event_from(&listener_guard) {
                    label.drain(&listener, &mut labeller);
                }
                CallbackProgression::Continue
            });
            drop(listener_guard);
            drop(tick);
            run.map(|_| ()).map_err(ipc("label wait"))
        });

        let ws = WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(ipc("waitset"))?;
        let listener_guard = ws
            .attach_notification(&step_listener)
            .map_err(ipc("attach"))?;
        let tick = ws.attach_interval(TICK).map_err(ipc("attach"))?;
        let (stream_tx, stream_rx) = std::sync::mpsc::channel();
        let rollout_halt = signals.clone();
        let server_name = cfg.name.clone();
        let rollout_thread = scope.spawn(move || {
            crate::rollout::run(&server_name, stream_rx, rollout_halt);
        });
        let mut sessions = Sessions::new(limits).with_streams(&cfg.name, stream_tx);
        match up_rx.recv() {
            Ok(Ok(())) => {}
            Ok(Err(e)) => {
                signals.store(true, Ordering::Relaxed);
                return Err(e);
            }
            Err(_) => return Err(ServeError::Ipc("label thread ended early".into())),
        }
        ready();
        let run = ws.wait_and_process(|id| {
            if id.has_event_from(&tick) {
                if stop.load(Ordering::Relaxed) {
                    return CallbackProgression::Stop;
                }
                let owners = sessions.owners();
                if !owners.is_empty() || !step.notifiers.is_empty() {
                    let alive = alive_nodes(&step.node);
                    for owner in owners.difference(&alive) {
                        sessions.drop_client(*owner);
                    }
                    step.forget(&alive);
                }
            }
            if id.has_event_from(&listener_guard) {
                step.drain(&step_listener, &mut sessions);
            }
            CallbackProgression::Continue
        });
        signals.store(true, Ordering::Relaxed);
        drop(listener_guard);
        drop(tick);
        drop(sessions);
        let result = run.map(|_| ()).map_err(ipc("step wait"));
        rollout_thread
            .join()
            .map_err(|_| ServeError::Ipc("rollout thread panicked".into()))?;
        label_thread
            .join()
            .map_err(|_| ServeError::Ipc("label thread panicked".into()))??;
        result
    })
}

/// Remove the stale iceoryx2 resources (shared memory, service files) of every dead node of this
/// user — what a killed server or client left behind. Returns `(cleaned, failed)`.
pub fn cleanup_dead() -> (u64, u64) {
    quiet_log();
    let Ok(node) = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    else {
        return (0, 0);
    };
    let s = node.try_cleanup_dead_nodes();
    if s.failed_cleanups > 0 && remove_unfinished_files(&node) > 0 {
        // The nodes those files held back can go now.
        let again = node.try_cleanup_dead_nodes();
        return (s.cleanups + again.cleanups, again.failed_cleanups);
    }
    (s.cleanups, s.failed_cleanups)
}

/// Remove the files a dead node was killed writing; returns how many were removed.
///
/// iceoryx2 writes a node's own files (its details, service and port tags) with the owner's
/// read-write permission and makes them read-only once written, and its listing skips a file
/// that is still read-write. So a process killed while it wrote one (a server killed while it
/// opens a client's event service, for example) leaves a file that no cleanup lists, and the
/// node's directory fails to be removed for ever (iceoryx2 0.10 reports the node as a failed
/// cleanup on every run). A tag is written before the node joins the service or port it names
/// and details before the node is announced, so nothing refers to such a file: removing it is
/// what the cleanup would have done. Only the directories of nodes iceoryx2 reports dead are
/// touched, and in them only read-write files of iceoryx2's prefix.
fn remove_unfinished_files(node: &Node<ipc::Service>) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let config = node.config();
    let root = std::path::PathBuf::from(config.global.node_dir().to_string());
    let prefix = config.global.prefix.to_string();
    let mut dead = Vec::new();
    let _ = Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(v) = state {
            dead.push(v.id().value());
        }
        CallbackProgression::Continue
    });
    let mut removed = 0;
    for id in dead {
        let Ok(entries) = std::fs::read_dir(root.join(id.to_string())) else {
            continue;
        };
        for entry in entries.flatten() {
            let unfinished = entry
                .metadata()
                .is_ok_and(|m| m.is_file() && m.permissions().mode() & 0o777 == 0o600);
            let ours = entry.file_name().to_string_lossy().starts_with(&prefix);
            if unfinished && ours && std::fs::remove_file(entry.path()).is_ok() {
                removed += 1;
            }
        }
    }
    removed
}

/// [`cleanup_dead`], as `quadnmpc serve --cleanup` runs it.
pub fn cleanup() -> (u64, u64) {
    cleanup_dead()
}
