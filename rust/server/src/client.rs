//! The client side: connect to a server by name, send requests, wait for their responses.
//!
//! A [`Client`] owns one iceoryx2 node (thread-safe flavour, so it can live inside a Python
//! object) with a client port on the step and label services and its own response event. A
//! [`Reply`] holds the response sample itself: its payload is read in place (zero copy) for as
//! long as the `Reply` lives, and it occupies one of the client's
//! [`crate::names::MAX_ACTIVE_REQUESTS`] request slots until dropped.

use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::pending_response::PendingResponse;
use iceoryx2::port::client::Client as ClientPort;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::*;
use iceoryx2::response::Response;
use iceoryx2::service::port_factory::event::PortFactory as EventFactory;

use crate::names::{check_name, quiet_log, rr_builder, Names, MAX_ACTIVE_REQUESTS};
use crate::protocol::{self, Request, RequestHeader, ResponseHeader, Status, REQUEST_HEADER_LEN};

type Svc = ipc_threadsafe::Service;
type Pending = PendingResponse<Svc, [u8], (), [u8], ()>;

/// Default time a client waits for a response.
pub const DEFAULT_TIMEOUT: Duration = Duration::from_secs(5);
/// How often a waiting client checks that the server is alive.
const LIVENESS: Duration = Duration::from_millis(50);

/// Why a request failed.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ClientError {
    /// No server of that name runs for this user.
    #[error("no quadnmpc server named `{name}` is running for this user ({detail})")]
    NoServer {
        /// Server name.
        name: String,
        /// What iceoryx2 said.
        detail: String,
    },
    /// Not a valid server name.
    #[error("{0}")]
    InvalidName(String),
    /// The server did not answer in time.
    #[error("the quadnmpc server `{name}` did not answer within {timeout:?}")]
    Timeout {
        /// Server name.
        name: String,
        /// The timeout.
        timeout: Duration,
    },
    /// The server process is gone.
    #[error("the quadnmpc server `{0}` is gone (its process died or stopped)")]
    ServerGone(String),
    /// The server refused the request.
    #[error("{message}")]
    Refused {
        /// Why.
        status: Status,
        /// The server's message.
        message: String,
    },
    /// Every request slot is held by live responses.
    #[error(
        "{0} responses of this client are still alive (held by arrays or objects): drop them, copy \
         the arrays you keep (np.array(x)) or use copy=True"
    )]
    TooManyLive(usize),
    /// A response that is not valid (a bug or a version mismatch).
    #[error("invalid response from the server: {0}")]
    Protocol(String),
    /// iceoryx2 failed.
    #[error("shared-memory transport error: {0}")]
    Ipc(String),
}

type Result<T> = std::result::Result<T, ClientError>;

fn ipc<E: core::fmt::Debug>(what: &'static str) -> impl FnOnce(E) -> ClientError {
    move |e| ClientError::Ipc(format!("{what}: {e:?}"))
}

/// Which service a request goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Target {
    /// Sessions of envs.
    Step,
    /// NMPC labels.
    Label,
}

struct Port {
    client: ClientPort<Svc, [u8], (), [u8], ()>,
    ready: Notifier<Svc>,
}

/// A connection to a server.
pub struct Client {
    node: Node<Svc>,
    step: Port,
    /// The label port, opened on first use (a client port costs a shared-memory segment).
    label: std::sync::Mutex<Option<Port>>,
    listener: Listener<Svc>,
    _own: EventFactory<Svc>,
    name: String,
    server_node: u128,
    timeout: Duration,
    spin: Duration,
    seq: AtomicU64,
    info: serde_json::Value,
}

/// A request on its way: wait for it with [`Client::wait`].
pub struct Sent {
    pending: Pending,
    seq: u64,
    op: u16,
}

/// A subscription to a rollout stream (see [`crate::rollout`]).
pub struct Subscription {
    subscriber: iceoryx2::port::subscriber::Subscriber<Svc, [u8], ()>,
    listener: Listener<Svc>,
    _service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<Svc, [u8], ()>,
    _event: EventFactory<Svc>,
    id: u64,
    finished: bool,
}

impl Subscription {
    /// The stream id.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// True once the stream's last chunk was read.
    pub fn finished(&self) -> bool {
        self.finished
    }
}

/// A chunk of a rollout stream: the shared-memory sample and its checked header.
pub struct Chunk {
    sample: iceoryx2::sample::Sample<Svc, [u8], ()>,
    header: ResponseHeader,
}

impl Chunk {
    /// The whole payload, in place in shared memory.
    pub fn payload(&self) -> &[u8] {
        self.sample.payload()
    }

    /// The checked header (`seq`: chunk index, `steps`: steps per chunk).
    pub fn header(&self) -> &ResponseHeader {
        &self.header
    }
}

/// A received response: the shared-memory sample and its checked header.
pub struct Reply {
    response: Response<Svc, [u8], ()>,
    _pending: Pending,
    header: ResponseHeader,
}

impl Reply {
    /// The whole payload (header included), in place in shared memory.
    pub fn payload(&self) -> &[u8] {
        self.response.payload()
    }

    /// The checked header.
    pub fn header(&self) -> &ResponseHeader {
        &self.header
    }

    /// The body section as UTF-8 (empty if absent or invalid).
    pub fn body(&self) -> &[u8] {
        protocol::body(self.payload(), &self.header)
    }
}

fn port(node: &Node<Svc>, rr: &str, ready: &str, name: &str) -> Result<Port> {
    let no_server = |e: &dyn core::fmt::Debug| ClientError::NoServer {
        name: name.into(),
        detail: format!("{e:?}"),
    };
    let rr = ServiceName::new(rr).map_err(ipc("service name"))?;
    let ready = ServiceName::new(ready).map_err(ipc("service name"))?;
    // The server fixed the limits: open with the same type and alignment, no further demands.
    let svc = rr_builder(node, &rr, 1).open().map_err(|e| match e {
        iceoryx2::service::builder::request_response::RequestResponseOpenError::DoesNotExist => {
            no_server(&e)
        }
        e => ClientError::Ipc(format!("opening {rr}: {e:?}")),
    })?;
    let client = svc
        .client_builder()
        .initial_max_slice_len(1 << 12)
        .allocation_strategy(AllocationStrategy::PowerOfTwo)
        .create()
        .map_err(|e| match format!("{e:?}") {
            s if s.contains("ExceedsMaxSupported") => ClientError::Refused {
                status: Status::Limit,
                message: format!("the server's max_clients is reached ({s})"),
            },
            s => ClientError::Ipc(format!("client port: {s}")),
        })?;
    let ready = node
        .service_builder(&ready)
        .event()
        .open()
        .map_err(|e| no_server(&e))?
        .notifier_builder()
        .create()
        .map_err(ipc("notifier"))?;
    Ok(Port { client, ready })
}

impl Client {
    /// Connect to the server `name`, waiting at most `timeout` for each response.
    pub fn connect(name: &str, timeout: Duration) -> Result<Self> {
        quiet_log();
        check_name(name).map_err(ClientError::InvalidName)?;
        let names = Names::new(name);
        let node = NodeBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(ipc("node"))?;
        let id = node.id().value();
        let own = node
            .service_builder(&ServiceName::new(&names.client(id)).map_err(ipc("service name"))?)
            .event()
            .max_notifiers(4)
            .max_listeners(1)
            .max_nodes(4)
            .create()
            .map_err(ipc("response event"))?;
        let listener = own.listener_builder().create().map_err(ipc("listener"))?;
        let step = port(&node, &names.step, &names.step_ready, name)?;
        let mut c = Self {
            node,
            step,
            label: std::sync::Mutex::new(None),
            listener,
            _own: own,
            name: name.into(),
            server_node: 0,
            timeout,
            spin: Duration::from_micros(30),
            seq: AtomicU64::new(1),
            info: serde_json::Value::Null,
        };
        let reply = c.request(&Request::Ping)?;
        let info: serde_json::Value = serde_json::from_slice(reply.body())
            .map_err(|e| ClientError::Protocol(format!("ping reply: {e}")))?;
        c.server_node = info["node"]
            .as_str()
            .and_then(|s| u128::from_str_radix(s, 16).ok())
            .ok_or_else(|| ClientError::Protocol("ping reply without a node id".into()))?;
        c.info = info;
        Ok(c)
    }

    /// What the server said of itself (version, limits, pid).
    pub fn info(&self) -> &serde_json::Value {
        &self.info
    }

    /// The server's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// This client's node id (owner of its sessions).
    pub fn id(&self) -> u128 {
        self.node.id().value()
    }

    /// The response timeout.
    pub fn timeout(&self) -> Duration {
        self.timeout
    }

    /// Set the response timeout.
    pub fn set_timeout(&mut self, timeout: Duration) {
        self.timeout = timeout;
    }

    /// Send a typed request (see [`crate::remote`] for sessions, labels and streams built on
    /// it).
    pub fn send(&self, request: &Request<'_>) -> Result<Sent> {
        let e = request
            .encode()
            .map_err(|e| ClientError::Protocol(e.to_string()))?;
        let parts: Vec<&[u8]> = e.body.iter().map(|b| &**b).collect();
        let target = if request.for_label_service() {
            Target::Label
        } else {
            Target::Step
        };
        self.send_parts(target, e.header, &parts)
    }

    /// [`Client::send`] then [`Client::wait`].
    pub fn request(&self, request: &Request<'_>) -> Result<Reply> {
        let sent = self.send(request)?;
        self.wait(sent)
    }

    /// Send a request built by hand: `header` (its magic, version, seq, client and body
    /// length are filled in) followed by the concatenated `body` parts. For tests of
    /// malformed requests; [`Client::send`] encodes a typed one.
    pub fn send_parts(
        &self,
        target: Target,
        mut header: RequestHeader,
        body: &[&[u8]],
    ) -> Result<Sent> {
        let label;
        let port: &Port = match target {
            Target::Step => &self.step,
            Target::Label => {
                label = self.label_port()?;
                label.as_ref().expect("opened by label_port")
            }
        };
        let body_len: usize = body.iter().map(|b| b.len()).sum();
        header.seq = self.seq.fetch_add(1, Ordering::Relaxed);
        header.set_client_id(self.id());
        header.body_len = body_len as u64;
        let mut req = port
            .client
            .loan_slice(REQUEST_HEADER_LEN + body_len)
            .map_err(|e| match e {
                iceoryx2::port::LoanError::ExceedsMaxLoans => {
                    ClientError::TooManyLive(MAX_ACTIVE_REQUESTS)
                }
                e => ClientError::Ipc(format!("loan: {e:?}")),
            })?;
        let out = req.payload_mut();
        out[..REQUEST_HEADER_LEN].copy_from_slice(bytemuck::bytes_of(&header));
        let mut at = REQUEST_HEADER_LEN;
        for b in body {
            out[at..at + b.len()].copy_from_slice(b);
            at += b.len();
        }
        let pending = req.send().map_err(|e| match e {
            iceoryx2::port::client::RequestSendError::ExceedsMaxActiveRequests => {
                ClientError::TooManyLive(MAX_ACTIVE_REQUESTS)
            }
            e => ClientError::Ipc(format!("send: {e:?}")),
        })?;
        if pending.number_of_server_connections() == 0 {
            return Err(ClientError::ServerGone(self.name.clone()));
        }
        port.ready.notify().map_err(ipc("notify"))?;
        Ok(Sent {
            pending,
            seq: header.seq,
            op: header.op,
        })
    }

    /// Send `payload` exactly as given (no header is filled in: for tests of malformed
    /// requests). The response is matched by order, not by sequence number.
    pub fn send_raw(&self, target: Target, payload: &[u8]) -> Result<Sent> {
        let label;
        let port: &Port = match target {
            Target::Step => &self.step,
            Target::Label => {
                label = self.label_port()?;
                label.as_ref().expect("opened by label_port")
            }
        };
        let mut req = port.client.loan_slice(payload.len()).map_err(ipc("loan"))?;
        req.payload_mut().copy_from_slice(payload);
        let pending = req.send().map_err(ipc("send"))?;
        port.ready.notify().map_err(ipc("notify"))?;
        Ok(Sent {
            pending,
            seq: u64::MAX,
            op: 0,
        })
    }

    /// The label port (opened on first use), locked.
    fn label_port(&self) -> Result<std::sync::MutexGuard<'_, Option<Port>>> {
        let mut g = self.label.lock().unwrap_or_else(|p| p.into_inner());
        if g.is_none() {
            let names = Names::new(&self.name);
            *g = Some(port(
                &self.node,
                &names.label,
                &names.label_ready,
                &self.name,
            )?);
        }
        Ok(g)
    }

    /// True while the server's node is alive.
    fn server_alive(&self) -> bool {
        let mut alive = false;
        let listed = Node::<Svc>::list(self.node.config(), |state| {
            if let NodeState::Alive(v) = &state {
                if v.id().value() == self.server_node {
                    alive = true;
                    return CallbackProgression::Stop;
                }
            }
            CallbackProgression::Continue
        });
        alive || listed.is_err()
    }

    /// Wait for the response of `sent` (at most the timeout). A refused request is
    /// [`ClientError::Refused`].
    pub fn wait(&self, sent: Sent) -> Result<Reply> {
        let response = self.poll(&self.listener, || {
            sent.pending.receive().map_err(ipc("receive"))
        })?;
        self.check(sent, response)
    }

    /// Call `attempt` until it yields a value: spin for the first [`Client::spin`], then block
    /// on `listener` in slices, checking every [`LIVENESS`] that the server is alive; at most
    /// the timeout.
    fn poll<T>(
        &self,
        listener: &Listener<Svc>,
        mut attempt: impl FnMut() -> Result<Option<T>>,
    ) -> Result<T> {
        let start = Instant::now();
        let mut next_check = LIVENESS;
        loop {
            if let Some(v) = attempt()? {
                return Ok(v);
            }
            let waited = start.elapsed();
            if waited < self.spin {
                std::hint::spin_loop();
                continue;
            }
            if waited >= self.timeout {
                return Err(ClientError::Timeout {
                    name: self.name.clone(),
                    timeout: self.timeout,
                });
            }
            if waited >= next_check {
                next_check = waited + LIVENESS;
                if self.server_node != 0 && !self.server_alive() {
                    return Err(ClientError::ServerGone(self.name.clone()));
                }
            }
            let slice = (next_check.saturating_sub(waited)).min(self.timeout - waited);
            let _ = listener.timed_wait(|_| {}, slice);
        }
    }

    fn check(&self, sent: Sent, response: Response<Svc, [u8], ()>) -> Result<Reply> {
        let header = protocol::response_header(response.payload())
            .map_err(|e| ClientError::Protocol(e.to_string()))?;
        if sent.seq != u64::MAX && (header.seq != sent.seq || header.op != sent.op) {
            return Err(ClientError::Protocol(format!(
                "response to request {}/{} for request {}/{}",
                header.op, header.seq, sent.op, sent.seq
            )));
        }
        let reply = Reply {
            response,
            _pending: sent.pending,
            header,
        };
        match Status::from_code(header.status) {
            Status::Ok => Ok(reply),
            status => Err(ClientError::Refused {
                status,
                message: String::from_utf8_lossy(reply.body()).into_owned(),
            }),
        }
    }

    /// Subscribe to rollout stream `id` of this server.
    pub fn subscribe(&self, id: u64) -> Result<Subscription> {
        let (service, event) = crate::rollout::stream_names(&self.name, id);
        let missing = |e: &dyn core::fmt::Debug| ClientError::Refused {
            status: Status::UnknownSession,
            message: format!("no rollout stream {id} on server `{}` ({e:?})", self.name),
        };
        let svc = self
            .node
            .service_builder(&ServiceName::new(&service).map_err(ipc("service name"))?)
            .publish_subscribe::<[u8]>()
            .payload_alignment(Alignment::new(protocol::ALIGN).expect("power of two"))
            .open()
            .map_err(|e| missing(&e))?;
        let subscriber = svc
            .subscriber_builder()
            .buffer_size(crate::rollout::SUBSCRIBER_BUFFER)
            .create()
            .map_err(|e| match format!("{e:?}") {
                s if s.contains("ExceedsMaxSupported") => ClientError::Refused {
                    status: Status::Limit,
                    message: format!("stream {id} has its maximum of subscribers ({s})"),
                },
                s => ClientError::Ipc(format!("subscriber: {s}")),
            })?;
        let ev = self
            .node
            .service_builder(&ServiceName::new(&event).map_err(ipc("service name"))?)
            .event()
            .open()
            .map_err(|e| missing(&e))?;
        let listener = ev
            .listener_builder()
            .create()
            .map_err(|e| match format!("{e:?}") {
                s if s.contains("ExceedsMaxSupported") => ClientError::Refused {
                    status: Status::Limit,
                    message: format!("stream {id} has its maximum of subscribers ({s})"),
                },
                s => ClientError::Ipc(format!("stream listener: {s}")),
            })?;
        Ok(Subscription {
            subscriber,
            listener,
            _service: svc,
            _event: ev,
            id,
            finished: false,
        })
    }

    /// The next chunk of `sub` (waiting at most the timeout); `None` once the stream's last
    /// chunk was read.
    pub fn next_chunk(&self, sub: &mut Subscription) -> Result<Option<Chunk>> {
        if sub.finished {
            return Ok(None);
        }
        let subscriber = &sub.subscriber;
        let sample = self.poll(&sub.listener, || {
            subscriber.receive().map_err(|e| match e {
                iceoryx2::port::ReceiveError::ExceedsMaxBorrows => {
                    ClientError::TooManyLive(crate::rollout::SUBSCRIBER_BUFFER)
                }
                e => ClientError::Ipc(format!("receive: {e:?}")),
            })
        })?;
        let header = protocol::response_header(sample.payload())
            .map_err(|e| ClientError::Protocol(e.to_string()))?;
        if header.flags & protocol::response_flags::LAST_CHUNK != 0 {
            sub.finished = true;
        }
        Ok(Some(Chunk { sample, header }))
    }

    /// [`Client::send_parts`] then [`Client::wait`].
    pub fn request_parts(
        &self,
        target: Target,
        header: RequestHeader,
        body: &[&[u8]],
    ) -> Result<Reply> {
        let sent = self.send_parts(target, header, body)?;
        self.wait(sent)
    }
}
