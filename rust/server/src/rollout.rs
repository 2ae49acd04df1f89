//! Rollout streams: envs flown closed loop by an expert on the server, published as fixed-size
//! chunks of transitions over iceoryx2 publish–subscribe.
//!
//! A client opens a stream ([`crate::protocol::Op::StreamOpen`]), subscribes to its service
//! `quadnmpc/NAME/rollout/ID` (and its event `…/ready`), then starts it
//! ([`crate::protocol::Op::StreamStart`]). Each chunk holds `T` consecutive steps of all `n`
//! envs as `[T, n, …]` arrays (see [`chunk`]); its header's `seq` numbers the chunks from 0 so a
//! reader sees any gap. Any number of other subscribers may attach to the same service. A
//! subscriber that stops reading makes the server wait (no chunk is dropped) for up to
//! [`STALL_TIMEOUT`]; past it that subscriber misses the chunk (its `seq` jumps) and the stream
//! goes on for the others.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, Sender};
use std::sync::Arc;
use std::time::Duration;

use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::prelude::*;
use quadnmpc_env::{ActionMode, BatchEnv, Expert, NA};
use rand_core::{Rng, SeedableRng};
use rand_xoshiro::Xoshiro256PlusPlus;

use crate::protocol::{self, Layout, ResponseHeader};

/// How long a full subscriber may hold up a stream before it misses a chunk.
pub const STALL_TIMEOUT: Duration = Duration::from_secs(10);
/// Chunks a subscriber buffers before the stream waits for it.
pub const SUBSCRIBER_BUFFER: usize = 4;
/// Subscribers of one stream.
pub const MAX_SUBSCRIBERS: usize = 8;

/// Section indices of a chunk (all `[T, n, …]`, row-major).
pub mod chunk {
    /// Observations before the action, f32 `[T, n, obs_dim]`.
    pub const OBS: usize = 0;
    /// Observations after the action, f32 `[T, n, obs_dim]` (the terminal observation where
    /// the episode ended; the env is then reset for the next row).
    pub const NEXT_OBS: usize = 1;
    /// Actions applied (the expert's plus noise, clipped to the action space), f32 `[T, n, 4]`.
    pub const ACTION: usize = 2;
    /// The expert's actions, f32 `[T, n, 4]`.
    pub const EXPERT: usize = 3;
    /// Rewards, f64 `[T, n]`.
    pub const REWARD: usize = 4;
    /// Terminated, bool `[T, n]`.
    pub const TERMINATED: usize = 5;
    /// Truncated, bool `[T, n]`.
    pub const TRUNCATED: usize = 6;
    /// True states before the action, f64 `[T, n, 12]`.
    pub const STATE: usize = 7;
    /// Episode times before the action [s], f64 `[T, n]`.
    pub const TIME: usize = 8;
    /// Episode index of each env (counting from 0 per env), u32 `[T, n]`.
    pub const EPISODE: usize = 9;
}

pub use crate::protocol::StreamSpec;

/// The sections of one chunk of `T` steps of `n` envs, all `[T, n, …]` row-major.
#[derive(Debug, Clone, Copy)]
pub struct ChunkView<'a> {
    /// Steps `T`.
    pub steps: usize,
    /// Envs `n`.
    pub num_envs: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// See [`chunk::OBS`].
    pub obs: &'a [f32],
    /// See [`chunk::NEXT_OBS`].
    pub next_obs: &'a [f32],
    /// See [`chunk::ACTION`].
    pub action: &'a [f32],
    /// See [`chunk::EXPERT`].
    pub expert_action: &'a [f32],
    /// See [`chunk::REWARD`].
    pub reward: &'a [f64],
    /// See [`chunk::TERMINATED`].
    pub terminated: &'a [bool],
    /// See [`chunk::TRUNCATED`].
    pub truncated: &'a [bool],
    /// See [`chunk::STATE`].
    pub state: &'a [f64],
    /// See [`chunk::TIME`].
    pub time: &'a [f64],
    /// See [`chunk::EPISODE`].
    pub episode: &'a [u32],
}

/// The sections of a chunk whose header `h` was checked by [`protocol::response_header`].
pub fn chunk_view<'a>(
    payload: &'a [u8],
    h: &ResponseHeader,
) -> Result<ChunkView<'a>, protocol::DecodeError> {
    let (n, d, t) = (h.count as usize, h.obs_dim as usize, h.steps as usize);
    let rows = n * t;
    let f32s = |k: usize, w: usize| protocol::section::<f32>(payload, h, k, rows * w);
    let f64s = |k: usize, w: usize| protocol::section::<f64>(payload, h, k, rows * w);
    let bools = |k: usize| protocol::checked_section::<bool>(payload, h, k, rows);
    Ok(ChunkView {
        steps: t,
        num_envs: n,
        obs_dim: d,
        obs: f32s(chunk::OBS, d)?,
        next_obs: f32s(chunk::NEXT_OBS, d)?,
        action: f32s(chunk::ACTION, NA)?,
        expert_action: f32s(chunk::EXPERT, NA)?,
        reward: f64s(chunk::REWARD, 1)?,
        terminated: bools(chunk::TERMINATED)?,
        truncated: bools(chunk::TRUNCATED)?,
        state: f64s(chunk::STATE, 12)?,
        time: f64s(chunk::TIME, 1)?,
        episode: protocol::section::<u32>(payload, h, chunk::EPISODE, rows)?,
    })
}

/// The layout of a chunk of `t` steps of `n` envs.
pub fn chunk_layout(n: usize, d: usize, t: usize) -> Layout {
    let rows = n * t;
    let mut l = Layout::default();
    l.add(chunk::OBS, rows * d * 4);
    l.add(chunk::NEXT_OBS, rows * d * 4);
    l.add(chunk::ACTION, rows * NA * 4);
    l.add(chunk::EXPERT, rows * NA * 4);
    l.add(chunk::REWARD, rows * 8);
    l.add(chunk::TERMINATED, rows);
    l.add(chunk::TRUNCATED, rows);
    l.add(chunk::STATE, rows * 12 * 8);
    l.add(chunk::TIME, rows * 8);
    l.add(chunk::EPISODE, rows * 4);
    l
}

/// Service names of stream `id` of server `name`: `(samples, event)`.
pub fn stream_names(name: &str, id: u64) -> (String, String) {
    let s = format!("quadnmpc/{name}/rollout/{id}");
    let e = format!("{s}/ready");
    (s, e)
}

/// A request to the rollout thread.
pub(crate) enum Command {
    /// Create the publisher of a stream (paused); the reply says whether it worked.
    Open {
        id: u64,
        env: Box<BatchEnv>,
        expert: Box<Expert>,
        spec: Box<StreamSpec>,
        /// Set when the stream is closed (or its owner died): stop waiting for readers.
        closing: Arc<AtomicBool>,
        reply: Sender<Result<(), String>>,
    },
    /// Start (or resume) a stream.
    Start(u64),
    /// Stop and remove a stream.
    Close(u64),
}

struct Stream {
    id: u64,
    env: BatchEnv,
    expert: Expert,
    spec: StreamSpec,
    publisher: Publisher<ipc::Service, [u8], ()>,
    notifier: Notifier<ipc::Service>,
    _service:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], ()>,
    _event: iceoryx2::service::port_factory::event::PortFactory<ipc::Service>,
    rng: Xoshiro256PlusPlus,
    episodes: Vec<u32>,
    chunks: u64,
    running: bool,
    actions: Vec<f32>,
}

/// A standard normal sample (Box–Muller).
fn gaussian(rng: &mut Xoshiro256PlusPlus) -> f64 {
    let u1 = ((rng.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64;
    let u2 = (rng.next_u64() >> 11) as f64 / (1u64 << 53) as f64;
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

impl Stream {
    fn open(
        node: &Node<ipc::Service>,
        server: &str,
        id: u64,
        (env, expert, spec): (BatchEnv, Expert, StreamSpec),
        closing: Arc<AtomicBool>,
        halt: Arc<AtomicBool>,
    ) -> Result<Self, String> {
        let (s, e) = stream_names(server, id);
        let name = |x: &str| ServiceName::new(x).map_err(|err| format!("{err:?}"));
        let align = Alignment::new(protocol::ALIGN).expect("8 is a power of two");
        let service = node
            .service_builder(&name(&s)?)
            .publish_subscribe::<[u8]>()
            .payload_alignment(align)
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(SUBSCRIBER_BUFFER)
            .subscriber_max_borrowed_samples(SUBSCRIBER_BUFFER)
            .history_size(0)
            .max_publishers(1)
            .max_subscribers(MAX_SUBSCRIBERS)
            .max_nodes(MAX_SUBSCRIBERS + 2)
            .create()
            .map_err(|err| format!("rollout service {s}: {err:?}"))?;
        let d = env.obs_dim();
        let len = chunk_layout(env.num_envs(), d, spec.chunk_steps).len;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(len)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                let give_up = closing.load(Ordering::Relaxed) || halt.load(Ordering::Relaxed);
                if give_up || info.elapsed_time >= STALL_TIMEOUT {
                    iceoryx2::port::BackpressureAction::DiscardData
                } else {
                    if info.retries > 64 {
                        std::thread::sleep(Duration::from_micros(200));
                    }
                    iceoryx2::port::BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|err| format!("rollout publisher: {err:?}"))?;
        let event = node
            .service_builder(&name(&e)?)
            .event()
            .max_notifiers(2)
            .max_listeners(MAX_SUBSCRIBERS)
            .max_nodes(MAX_SUBSCRIBERS + 2)
            .create()
            .map_err(|err| format!("rollout event {e}: {err:?}"))?;
        let notifier = event
            .notifier_builder()
            .create()
            .map_err(|err| format!("rollout notifier: {err:?}"))?;
        let n = env.num_envs();
        Ok(Self {
            id,
            rng: Xoshiro256PlusPlus::seed_from_u64(spec.seed),
            env,
            expert,
            spec,
            publisher,
            notifier,
            _service: service,
            _event: event,
            episodes: vec![0; n],
            chunks: 0,
            running: false,
            actions: vec![0.0; n * NA],
        })
    }

    /// Fly one chunk and publish it.
    fn produce(&mut self) -> Result<(), String> {
        let n = self.env.num_envs();
        let d = self.env.obs_dim();
        let t_steps = self.spec.chunk_steps;
        let layout = chunk_layout(n, d, t_steps);
        let mut sample = self
            .publisher
            .loan_slice(layout.len)
            .map_err(|e| format!("loan: {e:?}"))?;
        let mut header: ResponseHeader = bytemuck::Zeroable::zeroed();
        header.magic = protocol::MAGIC;
        header.version = protocol::PROTOCOL_VERSION;
        header.op = protocol::Op::StreamOpen as u16;
        header.seq = self.chunks;
        header.session = self.id;
        header.count = n as u32;
        header.obs_dim = d as u32;
        header.steps = t_steps as u32;
        header.sections = layout.sections;
        if self.spec.max_chunks.is_some_and(|m| self.chunks + 1 >= m) {
            header.flags |= protocol::response_flags::LAST_CHUNK;
        }
        let out = sample.payload_mut();
        out[..protocol::RESPONSE_HEADER_LEN].copy_from_slice(bytemuck::bytes_of(&header));
        let cfg = self.env.config().clone();
        let (lo, hi) = match cfg.action_mode {
            ActionMode::Raw => (cfg.u_min as f32, cfg.u_max as f32),
            _ => (-1.0, 1.0),
        };
        for t in 0..t_steps {
            let at = |k: usize, width: usize| {
                let r = layout.range(k);
                let w = r.len() / t_steps;
                debug_assert_eq!(w % width.max(1), 0);
                r.start + t * w..r.start + (t + 1) * w
            };
            out[at(chunk::OBS, d)].copy_from_slice(bytemuck::cast_slice(self.env.observations()));
            out[at(chunk::STATE, 12)].copy_from_slice(bytemuck::cast_slice(self.env.states()));
            out[at(chunk::TIME, 1)].copy_from_slice(bytemuck::cast_slice(self.env.times()));
            out[at(chunk::EPISODE, 1)].copy_from_slice(bytemuck::cast_slice(&self.episodes));
            let expert = self.expert.actions(&self.env).map_err(|e| e.to_string())?;
            out[at(chunk::EXPERT, NA)].copy_from_slice(bytemuck::cast_slice(expert));
            self.actions.copy_from_slice(expert);
            if self.spec.noise > 0.0 {
                for a in &mut self.actions {
                    *a = (*a + (self.spec.noise * gaussian(&mut self.rng)) as f32).clamp(lo, hi);
                }
            }
            out[at(chunk::ACTION, NA)].copy_from_slice(bytemuck::cast_slice(&self.actions));
            self.env.step(&self.actions).map_err(|e| e.to_string())?;
            let cur = self.env.current().view();
            out[at(chunk::REWARD, 1)].copy_from_slice(bytemuck::cast_slice(cur.rewards));
            out[at(chunk::TERMINATED, 1)].copy_from_slice(bytemuck::cast_slice(cur.terminated));
            out[at(chunk::TRUNCATED, 1)].copy_from_slice(bytemuck::cast_slice(cur.truncated));
            let next = at(chunk::NEXT_OBS, d);
            out[next.clone()].copy_from_slice(bytemuck::cast_slice(cur.obs));
            if let Some(term) = self.env.terminal() {
                let tv = term.view();
                for i in 0..n {
                    if cur.terminated[i] || cur.truncated[i] {
                        let row = next.start + i * d * 4..next.start + (i + 1) * d * 4;
                        out[row].copy_from_slice(bytemuck::cast_slice(&tv.obs[i * d..(i + 1) * d]));
                        self.episodes[i] += 1;
                    }
                }
            }
        }
        sample.send().map_err(|e| format!("publish: {e:?}"))?;
        let _ = self.notifier.notify();
        self.chunks += 1;
        if self.spec.max_chunks.is_some_and(|m| self.chunks >= m) {
            self.running = false;
        }
        Ok(())
    }
}

/// The rollout thread: runs the streams it is told about until `stop` is set.
pub(crate) fn run(server: &str, commands: Receiver<Command>, stop: Arc<AtomicBool>) {
    let Ok(node) = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
    else {
        return;
    };
    let mut streams: BTreeMap<u64, Stream> = BTreeMap::new();
    while !stop.load(Ordering::Relaxed) {
        let busy = streams.values().any(|s| s.running);
        let first = if busy {
            commands.try_recv().ok()
        } else {
            match commands.recv_timeout(crate::names::TICK) {
                Ok(c) => Some(c),
                Err(RecvTimeoutError::Timeout) => None,
                Err(RecvTimeoutError::Disconnected) => return,
            }
        };
        let mut next = first;
        while let Some(cmd) = next {
            match cmd {
                Command::Open {
                    id,
                    env,
                    expert,
                    spec,
                    closing,
                    reply,
                } => {
                    let parts = (*env, *expert, *spec);
                    let r =
                        Stream::open(&node, server, id, parts, closing, stop.clone()).map(|s| {
                            streams.insert(id, s);
                        });
                    let _ = reply.send(r);
                }
                Command::Start(id) => {
                    if let Some(s) = streams.get_mut(&id) {
                        s.running = s.spec.max_chunks.is_none_or(|m| s.chunks < m);
                    }
                }
                Command::Close(id) => {
                    streams.remove(&id);
                }
            }
            next = commands.try_recv().ok();
        }
        for s in streams.values_mut().filter(|s| s.running) {
            if s.produce().is_err() {
                s.running = false;
            }
        }
    }
}
