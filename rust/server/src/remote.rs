//! Typed clients on top of [`Client`]: a [`Session`] of envs (open, reset with a mask and
//! seeds, step with an expert, the expert's actions, the session methods, close), labels
//! ([`label`]) and rollout streams ([`open_stream`]). Every request is a
//! [`crate::protocol::Request`], so no caller builds headers or bodies itself; replies are returned as
//! [`Reply`]s, read in place with the `protocol` views ([`crate::protocol::step_view`],
//! [`crate::protocol::expert_actions`], [`crate::protocol::label_view`], [`crate::rollout::chunk_view`]).

use quadnmpc_env::EnvConfig;
use quadnmpc_plant::QuadParams;
use serde::de::DeserializeOwned;

use crate::client::{Client, ClientError, Reply, Sent, Subscription};
use crate::protocol::{Call, ExpertId, LabelSpec, Request, SessionInfo, StreamInfo, StreamSpec};

type Result<T> = std::result::Result<T, ClientError>;

fn json<T: DeserializeOwned>(reply: &Reply, what: &str) -> Result<T> {
    serde_json::from_slice(reply.body())
        .map_err(|e| ClientError::Protocol(format!("bad {what} reply: {e}")))
}

/// A session of envs on a server: what `Op::Open` created, stepped by the methods below. It
/// does not close itself when dropped (a client that holds its last response may still want
/// to read it); call [`Session::close`] or [`Session::close_nowait`]. The server frees the
/// sessions of a client whose process is gone.
pub struct Session {
    client: Client,
    id: u64,
    num_envs: usize,
    obs_dim: usize,
    info: SessionInfo,
}

impl Session {
    /// Open a session of `num_envs` envs of `config` on `client`'s server.
    pub fn open(client: Client, config: &EnvConfig, num_envs: usize) -> Result<Self> {
        let reply = client.request(&Request::Open { config, num_envs })?;
        let h = *reply.header();
        let info: SessionInfo = json(&reply, "open")?;
        drop(reply);
        if h.count as usize != num_envs || h.obs_dim as usize != info.obs_dim {
            return Err(ClientError::Protocol(format!(
                "opened {} envs of obs_dim {} for a request of {num_envs}",
                h.count, h.obs_dim
            )));
        }
        Ok(Self {
            client,
            id: h.session,
            num_envs,
            obs_dim: info.obs_dim,
            info,
        })
    }

    /// The connection.
    pub fn client(&self) -> &Client {
        &self.client
    }

    /// The connection, to change its timeout.
    pub fn client_mut(&mut self) -> &mut Client {
        &mut self.client
    }

    /// The session id on the server.
    pub fn id(&self) -> u64 {
        self.id
    }

    /// Number of envs.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Observation width.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// What the server answered to the open: the configuration in force, the hover input.
    pub fn info(&self) -> &SessionInfo {
        &self.info
    }

    /// True if `reply` holds this session's step rows (a reply without rows: false; rows of
    /// another shape: a protocol error).
    pub fn has_rows(&self, reply: &Reply) -> Result<bool> {
        let h = reply.header();
        if !h.has_rows(0) {
            return Ok(false);
        }
        if h.count as usize != self.num_envs || h.obs_dim as usize != self.obs_dim {
            return Err(ClientError::Protocol(
                "the server answered with rows of another session".into(),
            ));
        }
        Ok(true)
    }

    /// Reset the envs where `mask` is true (every env if `None`), after seeding the
    /// `(env, seed)` pairs of `seeds`. The reply holds the step rows.
    pub fn reset(&self, mask: Option<&[bool]>, seeds: &[[u64; 2]]) -> Result<Reply> {
        if let Some(m) = mask.filter(|m| m.len() != self.num_envs) {
            return Err(ClientError::Refused {
                status: crate::protocol::Status::Shape,
                message: format!("mask must have {} values, got {}", self.num_envs, m.len()),
            });
        }
        self.client.request(&Request::Reset {
            session: self.id,
            mask,
            seeds,
        })
    }

    /// Send a step with `actions` (`[n, 4]`), and with `expert` the expert's actions for the
    /// new states; [`Session::wait`] receives it.
    pub fn send_step(&self, actions: &[f32], expert: Option<ExpertId>) -> Result<Sent> {
        self.client.send(&Request::Step {
            session: self.id,
            actions,
            expert,
        })
    }

    /// Wait for the reply of a request sent by [`Session::send_step`].
    pub fn wait(&self, sent: Sent) -> Result<Reply> {
        self.client.wait(sent)
    }

    /// [`Session::send_step`] then [`Session::wait`].
    pub fn step(&self, actions: &[f32], expert: Option<ExpertId>) -> Result<Reply> {
        let sent = self.send_step(actions, expert)?;
        self.wait(sent)
    }

    /// Solve `expert` for every env's current state: read with [`crate::protocol::expert_actions`]
    /// and [`crate::protocol::expert_inputs`].
    pub fn expert(&self, expert: ExpertId) -> Result<Reply> {
        self.client.request(&Request::Expert {
            session: self.id,
            expert,
            last: false,
        })
    }

    /// The actions and inputs of `expert`'s last solve, without solving again.
    pub fn last_expert(&self, expert: ExpertId) -> Result<Reply> {
        self.client.request(&Request::Expert {
            session: self.id,
            expert,
            last: true,
        })
    }

    /// Perform a session method; returns the reply (with the step rows once the session has
    /// been reset) and its result.
    pub fn call<T: DeserializeOwned>(&self, call: &Call) -> Result<(Reply, T)> {
        let reply = self.client.request(&Request::Call {
            session: self.id,
            call,
        })?;
        let value = json(&reply, "call")?;
        Ok((reply, value))
    }

    /// Parameters of env `i`'s episode.
    pub fn params(&self, i: usize) -> Result<(Reply, QuadParams)> {
        self.call(&Call::Params { i })
    }

    /// Trajectory phase of env `i` [s].
    pub fn phase(&self, i: usize) -> Result<(Reply, f64)> {
        self.call(&Call::Phase { i })
    }

    /// The external force on every env during its next step [N].
    pub fn disturbance_forces(&self) -> Result<(Reply, Vec<[f64; 3]>)> {
        self.call(&Call::DisturbanceForces)
    }

    /// Close the session and wait for the server to free it.
    pub fn close(&self) -> Result<()> {
        self.client
            .request(&Request::Close { session: self.id })
            .map(drop)
    }

    /// Ask the server to close the session without waiting (for `Drop`).
    pub fn close_nowait(&self) {
        let _ = self.client.send(&Request::Close { session: self.id });
    }
}

/// Label `times.len()` items with the NMPC of `spec` on `client`'s server (its label
/// service): read the reply with [`crate::protocol::label_view`].
pub fn label(
    client: &Client,
    spec: &LabelSpec,
    states: &[f64],
    times: &[f64],
    windows: &[f64],
) -> Result<Reply> {
    let n = times.len();
    let width = spec.reference.width() * spec.settings.horizon;
    if states.len() != n * quadnmpc_plant::NX || windows.len() != n * width {
        return Err(ClientError::Refused {
            status: crate::protocol::Status::Shape,
            message: format!(
                "{n} items need {} state and {} window values, got {} and {}",
                n * quadnmpc_plant::NX,
                n * width,
                states.len(),
                windows.len()
            ),
        });
    }
    client.request(&Request::Label {
        spec,
        states,
        times,
        windows,
    })
}

/// Open a rollout stream of `num_envs` envs flown by `expert`, subscribe to it and start it.
pub fn open_stream(
    client: &Client,
    spec: &StreamSpec,
    num_envs: usize,
    expert: ExpertId,
) -> Result<(StreamInfo, Subscription)> {
    let reply = client.request(&Request::StreamOpen {
        spec,
        num_envs,
        expert,
    })?;
    let info: StreamInfo = json(&reply, "stream open")?;
    drop(reply);
    let sub = client.subscribe(info.stream)?;
    client.request(&Request::StreamStart {
        stream: info.stream,
    })?;
    Ok((info, sub))
}

/// Stop and remove the stream `stream` (one its client opened).
pub fn close_stream(client: &Client, stream: u64) -> Result<()> {
    client.request(&Request::StreamClose { stream }).map(drop)
}

/// What the server says of itself now (a fresh ping): version, limits, load.
pub fn ping(client: &Client) -> Result<serde_json::Value> {
    let reply = client.request(&Request::Ping)?;
    json(&reply, "ping")
}
