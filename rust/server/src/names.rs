//! Names, limits and timing shared by the server and its client: the service names of a
//! server, the name rule, the request–response service's fixed limits and the tick.

use std::time::Duration;

use iceoryx2::prelude::*;

/// Name a plain `quadnmpc serve` uses.
pub const DEFAULT_NAME: &str = "default";
/// How often the server looks for dead clients and the stop flag.
pub const TICK: Duration = Duration::from_millis(100);
/// Requests a client may have in flight or held (live zero-copy responses) at once.
pub const MAX_ACTIVE_REQUESTS: usize = 8;

/// Quiet iceoryx2's own log (e.g. "no config file was loaded") unless `IOX2_LOG_LEVEL` asks
/// for more.
pub(crate) fn quiet_log() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| set_log_level_from_env_or(LogLevel::Error));
}

/// Check a server name: 1–64 of `[A-Za-z0-9_.-]` (the error is the message).
pub fn check_name(name: &str) -> Result<(), String> {
    let ok = !name.is_empty()
        && name.len() <= 64
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'));
    if ok {
        Ok(())
    } else {
        Err(format!(
            "server name `{name}` must be 1-64 letters, digits, '-', '_' or '.'"
        ))
    }
}

/// Service names of server `name`.
pub struct Names {
    /// Step request–response service.
    pub step: String,
    /// Its request event.
    pub step_ready: String,
    /// Label request–response service.
    pub label: String,
    /// Its request event.
    pub label_ready: String,
    /// Prefix of the per-client response events.
    pub client_prefix: String,
}

impl Names {
    /// The names of server `name`.
    pub fn new(name: &str) -> Self {
        Self {
            step: format!("quadnmpc/{name}/step"),
            step_ready: format!("quadnmpc/{name}/step/ready"),
            label: format!("quadnmpc/{name}/label"),
            label_ready: format!("quadnmpc/{name}/label/ready"),
            client_prefix: format!("quadnmpc/{name}/client/"),
        }
    }

    /// The response event of client `id`.
    pub fn client(&self, id: u128) -> String {
        format!("{}{id:032x}", self.client_prefix)
    }
}

/// The request–response service `name` with the server's fixed limits.
pub(crate) fn rr_builder<S: iceoryx2::service::Service>(
    node: &Node<S>,
    name: &ServiceName,
    max_clients: usize,
) -> iceoryx2::service::builder::request_response::Builder<[u8], (), [u8], (), S> {
    let align = Alignment::new(protocol_align()).expect("8 is a power of two");
    node.service_builder(name)
        .request_response::<[u8], [u8]>()
        .request_payload_alignment(align)
        .response_payload_alignment(align)
        .max_servers(1)
        .max_clients(max_clients)
        .max_nodes(max_clients + 2)
        .max_active_requests_per_client(MAX_ACTIVE_REQUESTS)
        .max_loaned_requests(2)
        .max_response_buffer_size(1)
        .max_borrowed_responses_per_pending_response(1)
}

const fn protocol_align() -> usize {
    crate::protocol::ALIGN
}

/// The server's limits; a request that would exceed one gets [`Status::Limit`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Limits {
    /// Client processes connected at once (fixed in the iceoryx2 services when they are created).
    pub max_clients: usize,
    /// Open sessions per client.
    pub max_sessions_per_client: usize,
    /// Envs of one session.
    pub max_envs_per_session: usize,
    /// Envs of all sessions together.
    pub max_total_envs: usize,
    /// Largest request or response payload [bytes].
    pub max_payload_bytes: usize,
    /// Items of one label request.
    pub max_label_items: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_clients: 16,
            max_sessions_per_client: 16,
            max_envs_per_session: 1 << 16,
            max_total_envs: 1 << 18,
            max_payload_bytes: 1 << 28,
            max_label_items: 1 << 16,
        }
    }
}
