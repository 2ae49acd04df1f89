//! The typed requests: every op with its arguments ([`Request`]), encoded into a header and body
//! parts in one place ([`Request::encode`]), and the serde types of the JSON a request or reply
//! carries ([`Call`], [`LabelSpec`], [`StreamSpec`], [`StreamInfo`]). The server decodes what
//! the client encodes here, so the two cannot drift apart.

use std::borrow::Cow;

use quadnmpc_env::{AutoresetMode, EnvConfig};
use quadnmpc_nmpc::NmpcSettings;
use quadnmpc_plant::QuadParams;
use serde::{Deserialize, Serialize};

use super::{aligned, flags, Op, RequestHeader};

/// An expert the server solves for (the code in [`RequestHeader::arg`] of [`Op::Step`],
/// [`Op::Expert`] and [`Op::StreamOpen`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum ExpertId {
    /// The NMPC of the seed's stated formulation (`NmpcSettings::paper()`).
    Paper = 0,
    /// The tuned NMPC (`NmpcSettings::tuned()`).
    Tuned = 1,
    /// The cascaded PID (`PidGains::default()`).
    Pid = 2,
}

impl ExpertId {
    /// Every expert, in code order.
    pub const ALL: [Self; 3] = [Self::Paper, Self::Tuned, Self::Pid];

    /// The expert called `name` (`"paper"`, `"tuned"` or `"pid"`).
    pub fn parse(name: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.name() == name)
    }

    /// The expert of a wire code.
    pub fn from_code(code: u64) -> Option<Self> {
        Self::ALL.into_iter().find(|e| e.code() == code)
    }

    /// Its wire code.
    pub fn code(self) -> u64 {
        self as u64
    }

    /// Its name.
    pub fn name(self) -> &'static str {
        match self {
            Self::Paper => "paper",
            Self::Tuned => "tuned",
            Self::Pid => "pid",
        }
    }
}

/// A rarely used session method ([`Op::Call`]), as JSON `{"method": …, "args": {…}}`. The
/// reply's body is JSON: [`QuadParams`] for `Params`, a number for `Phase`, `[[fx, fy, fz], …]`
/// for `DisturbanceForces`, `null` for the setters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(
    tag = "method",
    content = "args",
    rename_all = "snake_case",
    deny_unknown_fields
)]
pub enum Call {
    /// Parameters of env `i`'s episode.
    Params {
        /// Env index.
        i: usize,
    },
    /// Trajectory phase of env `i` [s].
    Phase {
        /// Env index.
        i: usize,
    },
    /// The external force on every env during its next step [N].
    DisturbanceForces,
    /// Overwrite env `i`'s state.
    SetState {
        /// Env index.
        i: usize,
        /// The 12-state.
        state: Vec<f64>,
    },
    /// Change the autoreset mode.
    SetAutoreset {
        /// The new mode.
        mode: AutoresetMode,
    },
    /// Change the episode length (`None`: no limit).
    SetMaxEpisodeSteps {
        /// Steps per episode.
        steps: Option<u32>,
    },
}

/// How the items of a label request give their reference.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReferenceKind {
    /// The reference of the task named by [`LabelSpec::task`].
    #[default]
    Task,
    /// Windows of 12-states `[n, N, 12]` in the body.
    States,
    /// Windows of positions `[n, N, 3]` in the body.
    Positions,
}

impl ReferenceKind {
    /// Floats per stage of a window in the body (0: no windows).
    pub fn width(self) -> usize {
        match self {
            Self::Task => 0,
            Self::States => quadnmpc_plant::NX,
            Self::Positions => 3,
        }
    }
}

/// The JSON header of a label request ([`Op::Label`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelSpec {
    /// The controller's settings, complete (e.g. `NmpcSettings::tuned()` serialized).
    pub settings: NmpcSettings,
    /// The model the controller assumes (default: the seed's table).
    #[serde(default)]
    pub params: Option<QuadParams>,
    /// Task whose reference the items track (with [`ReferenceKind::Task`]; default
    /// `"figure8"`).
    #[serde(default)]
    pub task: Option<String>,
    /// Where the reference comes from.
    #[serde(default)]
    pub reference: ReferenceKind,
}

/// What a rollout stream flies ([`Op::StreamOpen`]).
#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamSpec {
    /// The env configuration (autoreset is forced to same-step).
    #[serde(default)]
    pub config: EnvConfig,
    /// Steps per chunk.
    pub chunk_steps: usize,
    /// Standard deviation of the Gaussian noise added to the expert's action (in action units;
    /// DART-style), 0 for none.
    #[serde(default)]
    pub noise: f64,
    /// Seed of env `i` is `seed + i`; the noise generator is seeded with `seed`.
    #[serde(default)]
    pub seed: u64,
    /// Stop after this many chunks (`None`: until closed).
    #[serde(default)]
    pub max_chunks: Option<u64>,
}

/// The reply of [`Op::Open`] (its header also names the session, its envs and `obs_dim`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SessionInfo {
    /// The configuration in force (defaults filled in).
    pub config: EnvConfig,
    /// The rotor inputs of action 0 [rad^2/s^2].
    pub hover_input: [f64; 4],
    /// Observation width.
    pub obs_dim: usize,
}

/// The reply of [`Op::StreamOpen`]: the stream and its services.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct StreamInfo {
    /// The stream's id.
    pub stream: u64,
    /// Its publish–subscribe service.
    pub service: String,
    /// Its event service.
    pub event: String,
    /// Envs it flies.
    pub num_envs: usize,
    /// Observation width.
    pub obs_dim: usize,
    /// Steps per chunk.
    pub chunk_steps: usize,
    /// Size of one chunk's payload [bytes].
    pub chunk_bytes: usize,
}

/// A request, typed. [`Request::encode`] turns it into the header and body parts the wire
/// format ([`Op`]) describes; array arguments are borrowed and sent without a copy.
#[derive(Debug, Clone, Copy)]
pub enum Request<'a> {
    /// [`Op::Ping`].
    Ping,
    /// [`Op::Open`] a session of `num_envs` envs.
    Open {
        /// Their configuration.
        config: &'a EnvConfig,
        /// Number of envs.
        num_envs: usize,
    },
    /// [`Op::Reset`].
    Reset {
        /// The session.
        session: u64,
        /// Reset only where true (`n` values), or every env.
        mask: Option<&'a [bool]>,
        /// `(env, seed)` pairs to seed first.
        seeds: &'a [[u64; 2]],
    },
    /// [`Op::Step`].
    Step {
        /// The session.
        session: u64,
        /// Actions `[n, 4]`.
        actions: &'a [f32],
        /// Also send this expert's actions for the new states.
        expert: Option<ExpertId>,
    },
    /// [`Op::Expert`].
    Expert {
        /// The session.
        session: u64,
        /// Which expert.
        expert: ExpertId,
        /// Return its last solve instead of solving again.
        last: bool,
    },
    /// [`Op::Call`].
    Call {
        /// The session.
        session: u64,
        /// The method.
        call: &'a Call,
    },
    /// [`Op::Close`].
    Close {
        /// The session.
        session: u64,
    },
    /// [`Op::Label`] `n` items (`states.len() / 12`).
    Label {
        /// Settings, model and reference kind.
        spec: &'a LabelSpec,
        /// States `[n, 12]`.
        states: &'a [f64],
        /// Times `[n]` [s].
        times: &'a [f64],
        /// Reference windows `[n, N, width]` (empty for [`ReferenceKind::Task`]).
        windows: &'a [f64],
    },
    /// [`Op::StreamOpen`].
    StreamOpen {
        /// What it flies.
        spec: &'a StreamSpec,
        /// Number of envs.
        num_envs: usize,
        /// The expert that flies them.
        expert: ExpertId,
    },
    /// [`Op::StreamStart`].
    StreamStart {
        /// The stream.
        stream: u64,
    },
    /// [`Op::StreamClose`].
    StreamClose {
        /// The stream.
        stream: u64,
    },
}

/// A request that cannot be encoded.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("{0}")]
pub struct EncodeError(pub String);

/// The header and body parts of a request (seq, client id and body length are filled in by
/// the client that sends it).
#[derive(Debug)]
pub struct Encoded<'a> {
    /// The header.
    pub header: RequestHeader,
    /// The body, in parts to concatenate.
    pub body: Vec<Cow<'a, [u8]>>,
}

fn count(n: usize, what: &str) -> Result<u32, EncodeError> {
    u32::try_from(n).map_err(|_| EncodeError(format!("{n} {what} do not fit one request")))
}

fn json<T: Serialize>(v: &T) -> Result<Vec<u8>, EncodeError> {
    serde_json::to_vec(v).map_err(|e| EncodeError(format!("cannot serialize the request: {e}")))
}

impl<'a> Request<'a> {
    /// The op.
    pub fn op(&self) -> Op {
        match self {
            Self::Ping => Op::Ping,
            Self::Open { .. } => Op::Open,
            Self::Reset { .. } => Op::Reset,
            Self::Step { .. } => Op::Step,
            Self::Expert { .. } => Op::Expert,
            Self::Call { .. } => Op::Call,
            Self::Close { .. } => Op::Close,
            Self::Label { .. } => Op::Label,
            Self::StreamOpen { .. } => Op::StreamOpen,
            Self::StreamStart { .. } => Op::StreamStart,
            Self::StreamClose { .. } => Op::StreamClose,
        }
    }

    /// True for the ops of the label service; the others go to the step service.
    pub fn for_label_service(&self) -> bool {
        matches!(self, Self::Label { .. })
    }

    /// The header and body of this request.
    pub fn encode(&self) -> Result<Encoded<'a>, EncodeError> {
        let mut h = RequestHeader::new(self.op());
        let mut body: Vec<Cow<'a, [u8]>> = Vec::new();
        match *self {
            Self::Ping => {}
            Self::Open { config, num_envs } => {
                h.count = count(num_envs, "envs")?;
                body.push(json(config)?.into());
            }
            Self::Reset {
                session,
                mask,
                seeds,
            } => {
                h.session = session;
                if let Some(m) = mask {
                    let mut bytes: Vec<u8> = m.iter().map(|&b| u8::from(b)).collect();
                    bytes.resize(aligned(m.len()), 0);
                    h.flags |= flags::MASK;
                    body.push(bytes.into());
                }
                h.arg = seeds.len() as u64;
                body.push(bytemuck::cast_slice(seeds).into());
            }
            Self::Step {
                session,
                actions,
                expert,
            } => {
                h.session = session;
                if let Some(e) = expert {
                    h.flags |= flags::EXPERT;
                    h.arg = e.code();
                }
                body.push(bytemuck::cast_slice(actions).into());
            }
            Self::Expert {
                session,
                expert,
                last,
            } => {
                h.session = session;
                h.arg = expert.code();
                if last {
                    h.flags |= flags::LAST;
                }
            }
            Self::Call { session, call } => {
                h.session = session;
                body.push(json(call)?.into());
            }
            Self::Close { session } => h.session = session,
            Self::Label {
                spec,
                states,
                times,
                windows,
            } => {
                let mut head = json(spec)?;
                h.arg = head.len() as u64;
                head.resize(aligned(head.len()), b' ');
                h.count = count(times.len(), "label items")?;
                body.extend([
                    head.into(),
                    bytemuck::cast_slice(states).into(),
                    bytemuck::cast_slice(times).into(),
                    bytemuck::cast_slice(windows).into(),
                ]);
            }
            Self::StreamOpen {
                spec,
                num_envs,
                expert,
            } => {
                h.count = count(num_envs, "envs")?;
                h.arg = expert.code();
                body.push(json(spec)?.into());
            }
            Self::StreamStart { stream } | Self::StreamClose { stream } => h.arg = stream,
        }
        Ok(Encoded { header: h, body })
    }

    /// The request as one payload (header and body, with `client` as the client id): what a
    /// client would send, for handlers tested without a transport.
    pub fn to_payload(&self, client: u128) -> Result<Vec<u8>, EncodeError> {
        let Encoded { mut header, body } = self.encode()?;
        header.set_client_id(client);
        header.body_len = body.iter().map(|b| b.len() as u64).sum();
        let mut out = bytemuck::bytes_of(&header).to_vec();
        for b in &body {
            out.extend_from_slice(b);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn calls_keep_their_wire_names() {
        let v = serde_json::to_value(Call::Params { i: 3 }).unwrap();
        assert_eq!(v, serde_json::json!({"method": "params", "args": {"i": 3}}));
        let v = serde_json::to_value(Call::SetAutoreset {
            mode: AutoresetMode::SameStep,
        })
        .unwrap();
        assert_eq!(v["args"]["mode"], "same_step");
        let c: Call =
            serde_json::from_str(r#"{"method": "disturbance_forces", "args": null}"#).unwrap();
        assert_eq!(c, Call::DisturbanceForces);
        assert!(serde_json::from_str::<Call>(r#"{"method": "nope"}"#).is_err());
        assert!(serde_json::from_str::<Call>(r#"{"method": "phase", "args": {"j": 1}}"#).is_err());
    }

    #[test]
    fn experts_round_trip_their_codes_and_names() {
        for e in ExpertId::ALL {
            assert_eq!(ExpertId::from_code(e.code()), Some(e));
            assert_eq!(ExpertId::parse(e.name()), Some(e));
        }
        assert_eq!(ExpertId::from_code(3), None);
        assert_eq!(ExpertId::parse("Tuned"), None);
    }

    #[test]
    fn a_masked_reset_pads_its_mask_and_counts_its_seeds() {
        let mask = [true, false, true];
        let seeds = [[0, 7], [2, 9]];
        let e = Request::Reset {
            session: 5,
            mask: Some(&mask),
            seeds: &seeds,
        }
        .encode()
        .unwrap();
        assert_eq!(e.header.session, 5);
        assert_eq!(e.header.flags, flags::MASK);
        assert_eq!(e.header.arg, 2);
        assert_eq!(&*e.body[0], &[1, 0, 1, 0, 0, 0, 0, 0]);
        assert_eq!(e.body[1].len(), 32);
    }
}
