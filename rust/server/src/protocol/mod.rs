//! The wire format: every request and response is one contiguous byte payload that starts with a
//! `#[repr(C)]` header ([`RequestHeader`], [`ResponseHeader`]), followed by 8-byte aligned
//! sections. Server and clients run on the same machine, so numbers are in native byte order.
//!
//! A response's header lists its sections as `(offset, length)` pairs in bytes from the start of
//! the payload ([`ResponseHeader::sections`]); which index means what depends on the op (the
//! `Section` constants for step payloads, [`label`] for labels). A client checks every section
//! against the payload's length and the expected element count before it reads it.

use bytemuck::{Pod, Zeroable};
use quadnmpc_env::EnvError;
use quadnmpc_nmpc::NmpcError;
use quadnmpc_plant::PlantError;

mod messages;
pub use messages::{
    Call, EncodeError, Encoded, ExpertId, LabelSpec, ReferenceKind, Request, SessionInfo,
    StreamInfo, StreamSpec,
};

/// `"QNMP"`: the first four bytes of every payload.
pub const MAGIC: u32 = u32::from_le_bytes(*b"QNMP");
/// Version of this wire format; a request of another version is refused with
/// [`Status::BadRequest`].
pub const PROTOCOL_VERSION: u16 = 1;
/// Alignment of every section [bytes].
pub const ALIGN: usize = 8;
/// Number of entries of [`ResponseHeader::sections`].
pub const NSECTIONS: usize = 26;

/// What a request asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Op {
    /// Is the server there? Body of the response: JSON server info (version, limits).
    Ping = 1,
    /// Open a session: `count` envs, body a JSON `EnvConfig`. The response names the session
    /// and carries `{"config": …, "hover_input": …}` as JSON in its body.
    Open = 2,
    /// Close `session` and free its envs.
    Close = 3,
    /// Reset (all envs, or those of the mask in the body when [`flags::MASK`] is set), after
    /// seeding the `arg` `(env, seed)` pairs of the body. Response: a step payload.
    Reset = 4,
    /// Step with the `[n, 4]` f32 actions of the body. Response: a step payload (with the
    /// expert's actions for the new state when [`flags::EXPERT`] is set, expert code in `arg`).
    Step = 5,
    /// The expert's actions (`arg` the expert code) for the current states: section
    /// [`Section::EXPERT`] (f32 `[n, 4]`) and the inputs (f64 `[n, 4]`) in [`Section::BODY`].
    Expert = 6,
    /// A rarely used method, as JSON `{"method": …, "args": {…}}`; the response carries the
    /// result as JSON in its body and, once the session has been reset, the step payload.
    Call = 7,
    /// Label a batch of states with the NMPC (see [`label`]).
    Label = 8,
    /// Open a rollout stream (paused): `count` envs, `arg` the expert code, body a JSON
    /// `StreamSpec`. The response's body names the stream's services (see `rollout`).
    StreamOpen = 9,
    /// Start the stream `arg`.
    StreamStart = 10,
    /// Stop and remove the stream `arg`.
    StreamClose = 11,
}

impl Op {
    /// The op of a wire code.
    pub fn from_code(code: u16) -> Option<Self> {
        Some(match code {
            1 => Self::Ping,
            2 => Self::Open,
            3 => Self::Close,
            4 => Self::Reset,
            5 => Self::Step,
            6 => Self::Expert,
            7 => Self::Call,
            8 => Self::Label,
            9 => Self::StreamOpen,
            10 => Self::StreamStart,
            11 => Self::StreamClose,
            _ => return None,
        })
    }
}

/// Request flags ([`RequestHeader::flags`]).
pub mod flags {
    /// [`super::Op::Reset`]: the body starts with an `n`-byte mask (1 = reset this env).
    pub const MASK: u32 = 1;
    /// [`super::Op::Step`]: add the expert's actions for the new state.
    pub const EXPERT: u32 = 2;
    /// [`super::Op::Expert`]: return the actions and inputs of the expert's last solve instead
    /// of solving again.
    pub const LAST: u32 = 4;
}

/// The outcome of a request ([`ResponseHeader::status`]); anything but `Ok` carries a UTF-8
/// message in [`Section::BODY`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u16)]
pub enum Status {
    /// Done.
    Ok = 0,
    /// Not a valid request: size, magic, protocol version or op.
    BadRequest = 1,
    /// No session of that id is open for this client.
    UnknownSession = 2,
    /// A setting or argument is invalid.
    InvalidParameter = 3,
    /// An array has the wrong shape.
    Shape = 4,
    /// An action or state is NaN or infinite.
    NonFinite = 5,
    /// The call is not valid now (e.g. `step` before `reset`).
    State = 6,
    /// An env index is out of range.
    IndexOutOfRange = 7,
    /// The server cannot allocate what the request needs.
    OutOfMemory = 8,
    /// A server limit (clients, sessions, envs, payload size) would be exceeded.
    Limit = 9,
    /// The server failed (a bug: please report it).
    Internal = 10,
    /// The NMPC reference is not usable.
    InvalidReference = 11,
    /// The NMPC controller failed.
    Controller = 12,
}

impl Status {
    /// The status of a wire code (unknown codes read as [`Status::Internal`]).
    pub fn from_code(code: u16) -> Self {
        match code {
            0 => Self::Ok,
            1 => Self::BadRequest,
            2 => Self::UnknownSession,
            3 => Self::InvalidParameter,
            4 => Self::Shape,
            5 => Self::NonFinite,
            6 => Self::State,
            7 => Self::IndexOutOfRange,
            8 => Self::OutOfMemory,
            9 => Self::Limit,
            11 => Self::InvalidReference,
            12 => Self::Controller,
            _ => Self::Internal,
        }
    }

    /// The status of a plant error: the one mapping from the crates' errors to statuses, which
    /// the server answers with and the Python bindings raise by (in process as over shared
    /// memory, so both raise the same class).
    pub fn of_plant(e: &PlantError) -> Self {
        match e {
            PlantError::InvalidParameter { .. } => Self::InvalidParameter,
            PlantError::Shape { .. } => Self::Shape,
            PlantError::NonFinite { .. } => Self::NonFinite,
            PlantError::Obstacle { value, .. } if !value.is_finite() => Self::NonFinite,
            PlantError::Obstacle { .. } => Self::InvalidParameter,
            PlantError::InvalidReference(_) => Self::InvalidReference,
            PlantError::Controller(_) => Self::Controller,
        }
    }

    /// The status of an env error (see [`Status::of_plant`]).
    pub fn of_env(e: &EnvError) -> Self {
        match e {
            EnvError::InvalidConfig { .. } => Self::InvalidParameter,
            EnvError::Shape { .. } => Self::Shape,
            EnvError::NonFiniteAction { .. } => Self::NonFinite,
            EnvError::Index { .. } => Self::IndexOutOfRange,
            EnvError::State(_) => Self::State,
            EnvError::Expert { .. } => Self::Controller,
            EnvError::OutOfMemory { .. } => Self::OutOfMemory,
            EnvError::Plant(p) => Self::of_plant(p),
        }
    }

    /// The status of an NMPC error (see [`Status::of_plant`]).
    pub fn of_nmpc(e: &NmpcError) -> Self {
        match e {
            NmpcError::InvalidSetting { .. } => Self::InvalidParameter,
            NmpcError::Shape { .. } => Self::Shape,
            NmpcError::QpSetup(_) => Self::Controller,
            NmpcError::Plant(p) => Self::of_plant(p),
        }
    }
}

/// The first 64 bytes of every request.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
#[repr(C)]
pub struct RequestHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`PROTOCOL_VERSION`].
    pub version: u16,
    /// [`Op`] code.
    pub op: u16,
    /// Sequence number, echoed in the response.
    pub seq: u64,
    /// Session id (0 for ops without a session).
    pub session: u64,
    /// The client's iceoryx2 node id (low, high 64 bits): sessions belong to it and are freed
    /// when that node dies.
    pub client: [u64; 2],
    /// Op-specific argument.
    pub arg: u64,
    /// Op-specific count (envs or items).
    pub count: u32,
    /// [`flags`].
    pub flags: u32,
    /// Length of the body after the header [bytes].
    pub body_len: u64,
}

/// Size of [`RequestHeader`] [bytes].
pub const REQUEST_HEADER_LEN: usize = core::mem::size_of::<RequestHeader>();

impl RequestHeader {
    /// A header for `op` with everything else zero.
    pub fn new(op: Op) -> Self {
        Self {
            magic: MAGIC,
            version: PROTOCOL_VERSION,
            op: op as u16,
            ..Zeroable::zeroed()
        }
    }

    /// The client node id as one number.
    pub fn client_id(&self) -> u128 {
        u128::from(self.client[0]) | (u128::from(self.client[1]) << 64)
    }

    /// Store `id` in [`Self::client`].
    pub fn set_client_id(&mut self, id: u128) {
        self.client = [id as u64, (id >> 64) as u64];
    }
}

/// The first bytes of every response.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Pod, Zeroable)]
#[repr(C)]
pub struct ResponseHeader {
    /// [`MAGIC`].
    pub magic: u32,
    /// [`PROTOCOL_VERSION`].
    pub version: u16,
    /// The request's op code.
    pub op: u16,
    /// [`Status`] code.
    pub status: u16,
    /// Zero.
    pub reserved: u16,
    /// Time steps of a rollout chunk (0 in responses).
    pub steps: u32,
    /// The request's sequence number.
    pub seq: u64,
    /// The session (the new one for [`Op::Open`]).
    pub session: u64,
    /// Envs (or label items) of the payload.
    pub count: u32,
    /// Observation width of the session.
    pub obs_dim: u32,
    /// Response flags ([`response_flags`]).
    pub flags: u32,
    /// Expert code + 1 whose actions [`Section::EXPERT`] holds (0: none).
    pub expert: u32,
    /// `(offset, length)` of each section [bytes]; `(0, 0)` if absent.
    pub sections: [[u64; 2]; NSECTIONS],
}

/// Size of [`ResponseHeader`] [bytes].
pub const RESPONSE_HEADER_LEN: usize = core::mem::size_of::<ResponseHeader>();

/// Response flags ([`ResponseHeader::flags`]).
pub mod response_flags {
    /// The step payload holds the current rows.
    pub const CURRENT: u32 = 1;
    /// The step payload also holds the terminal rows of a SAME_STEP step.
    pub const TERMINAL: u32 = 2;
    /// The payload holds the expert's actions.
    pub const EXPERT: u32 = 4;
    /// The last chunk of a rollout stream.
    pub const LAST_CHUNK: u32 = 8;
}

/// Section indices of a step payload: the twelve row buffers of the current step (`OBS` …
/// `REASON`), the same twelve of the terminal rows at `TERMINAL + k`, the expert's actions and a
/// free-form body.
#[derive(Debug, Clone, Copy)]
pub struct Section;

impl Section {
    /// Observations `[n, obs_dim]` f32.
    pub const OBS: usize = 0;
    /// States `[n, 12]` f64.
    pub const STATE: usize = 1;
    /// References `[n, 12]` f64.
    pub const REFERENCE: usize = 2;
    /// Rewards `[n]` f64.
    pub const REWARD: usize = 3;
    /// Reward terms `[n, 4]` f64.
    pub const REWARD_TERMS: usize = 4;
    /// Terminated `[n]` bool (one byte each).
    pub const TERMINATED: usize = 5;
    /// Truncated `[n]` bool.
    pub const TRUNCATED: usize = 6;
    /// Times `[n]` f64.
    pub const TIME: usize = 7;
    /// Step counts `[n]` u32.
    pub const STEP: usize = 8;
    /// Cost terms `[n, 3]` f64.
    pub const COST: usize = 9;
    /// Inputs `[n, 4]` f64.
    pub const INPUT: usize = 10;
    /// Done reasons `[n]` u8.
    pub const REASON: usize = 11;
    /// Offset of the terminal rows' sections.
    pub const TERMINAL: usize = 12;
    /// Expert actions `[n, 4]` f32.
    pub const EXPERT: usize = 24;
    /// JSON or an error message (UTF-8), or op-specific bytes.
    pub const BODY: usize = 25;
}

/// The label op ([`Op::Label`]).
///
/// Request body: a little JSON header (its length in [`RequestHeader::arg`], padded to
/// [`ALIGN`]) `{"settings": NmpcSettings, "params": QuadParams, "task": name,
/// "reference": "task"|"states"|"positions"}` (settings complete, as serde writes
/// `NmpcSettings`; params optional), then the states f64 `[n, 12]`,
/// the times f64 `[n]` and, for `"states"` / `"positions"`, the reference windows f64
/// `[n, N, 12|3]`. `n` is [`RequestHeader::count`].
pub mod label {
    /// Inputs `[n, 4]` f64.
    pub const U: usize = 0;
    /// Solve status codes `[n]` u8 (index into `SolveStatus::ALL`).
    pub const STATUS: usize = 1;
    /// Fallback flags `[n]` bool.
    pub const FALLBACK: usize = 2;
    /// OCP costs `[n]` f64.
    pub const COST: usize = 3;
    /// SQP iterations `[n]` u32.
    pub const ITERATIONS: usize = 4;
}

/// `len` rounded up to [`ALIGN`].
pub const fn aligned(len: usize) -> usize {
    len.div_ceil(ALIGN) * ALIGN
}

/// Lays out sections one after another from the end of the response header.
#[derive(Debug, Clone)]
pub struct Layout {
    /// `(offset, length)` of each section.
    pub sections: [[u64; 2]; NSECTIONS],
    /// Total payload length [bytes].
    pub len: usize,
}

impl Default for Layout {
    fn default() -> Self {
        Self {
            sections: [[0; 2]; NSECTIONS],
            len: RESPONSE_HEADER_LEN,
        }
    }
}

impl Layout {
    /// Reserve `bytes` for section `index`.
    pub fn add(&mut self, index: usize, bytes: usize) {
        self.len = aligned(self.len);
        self.sections[index] = [self.len as u64, bytes as u64];
        self.len += bytes;
    }

    /// The byte range of section `index`.
    pub fn range(&self, index: usize) -> core::ops::Range<usize> {
        let [o, l] = self.sections[index];
        o as usize..(o + l) as usize
    }

    /// The layout of a step payload of `n` envs with observations of `d` floats.
    pub fn step(n: usize, d: usize, terminal: bool, expert: bool) -> Self {
        let mut l = Self::default();
        let blocks = if terminal { 2 } else { 1 };
        for b in 0..blocks {
            let o = b * Section::TERMINAL;
            l.add(o + Section::OBS, n * d * 4);
            l.add(o + Section::STATE, n * 12 * 8);
            l.add(o + Section::REFERENCE, n * 12 * 8);
            l.add(o + Section::REWARD, n * 8);
            l.add(o + Section::REWARD_TERMS, n * quadnmpc_env::NREWARD * 8);
            l.add(o + Section::TERMINATED, n);
            l.add(o + Section::TRUNCATED, n);
            l.add(o + Section::TIME, n * 8);
            l.add(o + Section::STEP, n * 4);
            l.add(o + Section::COST, n * quadnmpc_env::NCOST * 8);
            l.add(o + Section::INPUT, n * quadnmpc_env::NA * 8);
            l.add(o + Section::REASON, n);
        }
        if expert {
            l.add(Section::EXPERT, n * quadnmpc_env::NA * 4);
        }
        l
    }
}

/// Why a payload could not be read.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum DecodeError {
    /// Shorter than its header.
    #[error("payload of {0} bytes is shorter than its header")]
    Short(usize),
    /// Not a quadnmpc payload.
    #[error("bad magic {0:#010x}: not a quadnmpc payload")]
    Magic(u32),
    /// Another protocol version.
    #[error("protocol version {got} is not supported (this side speaks {PROTOCOL_VERSION})")]
    Version {
        /// The payload's version.
        got: u16,
    },
    /// A section lies outside the payload, is misaligned or has the wrong size.
    #[error("section {index} ({offset}, {len}) does not fit a payload of {payload} bytes")]
    Section {
        /// Section index.
        index: usize,
        /// Its offset.
        offset: u64,
        /// Its length.
        len: u64,
        /// The payload's length.
        payload: usize,
    },
    /// A section's content is not valid for its type (e.g. a bool that is not 0 or 1).
    #[error("section {0} holds invalid values")]
    Content(usize),
}

/// Read the request header at the start of `payload`.
pub fn request_header(payload: &[u8]) -> Result<RequestHeader, DecodeError> {
    let h: RequestHeader = bytemuck::pod_read_unaligned(
        payload
            .get(..REQUEST_HEADER_LEN)
            .ok_or(DecodeError::Short(payload.len()))?,
    );
    if h.magic != MAGIC {
        return Err(DecodeError::Magic(h.magic));
    }
    if h.version != PROTOCOL_VERSION {
        return Err(DecodeError::Version { got: h.version });
    }
    Ok(h)
}

/// Read the response header at the start of `payload`, checking that every section lies inside
/// the payload and is aligned.
pub fn response_header(payload: &[u8]) -> Result<ResponseHeader, DecodeError> {
    let h: ResponseHeader = bytemuck::pod_read_unaligned(
        payload
            .get(..RESPONSE_HEADER_LEN)
            .ok_or(DecodeError::Short(payload.len()))?,
    );
    if h.magic != MAGIC {
        return Err(DecodeError::Magic(h.magic));
    }
    if h.version != PROTOCOL_VERSION {
        return Err(DecodeError::Version { got: h.version });
    }
    for (index, &[offset, len]) in h.sections.iter().enumerate() {
        let end = offset.checked_add(len);
        let bad = len > 0
            && (!(offset as usize).is_multiple_of(ALIGN)
                || offset < RESPONSE_HEADER_LEN as u64
                || end.is_none_or(|e| e > payload.len() as u64));
        if bad {
            return Err(DecodeError::Section {
                index,
                offset,
                len,
                payload: payload.len(),
            });
        }
    }
    Ok(h)
}

/// Section `index` of a payload whose header `h` was checked by [`response_header`], as `T`s;
/// `Err` unless it holds exactly `count` values.
pub fn section<'a, T: bytemuck::AnyBitPattern>(
    payload: &'a [u8],
    h: &ResponseHeader,
    index: usize,
    count: usize,
) -> Result<&'a [T], DecodeError> {
    let [offset, len] = h.sections[index];
    let err = DecodeError::Section {
        index,
        offset,
        len,
        payload: payload.len(),
    };
    if len as usize != count * core::mem::size_of::<T>() {
        return Err(err);
    }
    if len == 0 {
        return Ok(&[]);
    }
    let bytes = &payload[offset as usize..(offset + len) as usize];
    bytemuck::try_cast_slice(bytes).map_err(|_| err)
}

/// Section `index` as checked values (`bool`, `DoneReason`): `Err` if any byte is invalid.
pub fn checked_section<'a, T: bytemuck::CheckedBitPattern>(
    payload: &'a [u8],
    h: &ResponseHeader,
    index: usize,
    count: usize,
) -> Result<&'a [T], DecodeError> {
    let [offset, len] = h.sections[index];
    if len as usize != count * core::mem::size_of::<T>() {
        return Err(DecodeError::Section {
            index,
            offset,
            len,
            payload: payload.len(),
        });
    }
    if len == 0 {
        return Ok(&[]);
    }
    let bytes = &payload[offset as usize..(offset + len) as usize];
    bytemuck::checked::try_cast_slice(bytes).map_err(|_| DecodeError::Content(index))
}

/// The free-form body ([`Section::BODY`]) of a checked payload: JSON or an error message.
pub fn body<'a>(payload: &'a [u8], h: &ResponseHeader) -> &'a [u8] {
    let [o, l] = h.sections[Section::BODY];
    payload
        .get(o as usize..o.saturating_add(l) as usize)
        .unwrap_or_default()
}

impl ResponseHeader {
    /// True if the step payload holds the rows of `block` (0: current, 1: the terminal rows
    /// of a same-step autoreset).
    pub fn has_rows(&self, block: usize) -> bool {
        let bit = if block == 0 {
            response_flags::CURRENT
        } else {
            response_flags::TERMINAL
        };
        self.flags & bit != 0
    }

    /// The expert whose actions [`Section::EXPERT`] holds, if any.
    pub fn expert_id(&self) -> Option<ExpertId> {
        if self.flags & response_flags::EXPERT == 0 {
            return None;
        }
        self.expert
            .checked_sub(1)
            .and_then(|c| ExpertId::from_code(u64::from(c)))
    }
}

/// The expert's actions `[n, 4]` f32 of a checked payload ([`Op::Step`] with an expert, or
/// [`Op::Expert`]).
pub fn expert_actions<'a>(
    payload: &'a [u8],
    h: &ResponseHeader,
    n: usize,
) -> Result<&'a [f32], DecodeError> {
    section(payload, h, Section::EXPERT, n * quadnmpc_env::NA)
}

/// The expert's rotor inputs `[n, 4]` f64 of a checked [`Op::Expert`] payload.
pub fn expert_inputs<'a>(
    payload: &'a [u8],
    h: &ResponseHeader,
    n: usize,
) -> Result<&'a [f64], DecodeError> {
    section(payload, h, Section::BODY, n * quadnmpc_env::NA)
}

/// The sections of a checked [`Op::Label`] payload of `n` items.
#[derive(Debug, Clone, Copy)]
pub struct LabelView<'a> {
    /// Inputs `[n, 4]`.
    pub u: &'a [f64],
    /// Solve status codes (index into `SolveStatus::ALL`).
    pub status: &'a [u8],
    /// Fallback flags.
    pub fallback: &'a [bool],
    /// OCP costs.
    pub cost: &'a [f64],
    /// SQP iterations.
    pub iterations: &'a [u32],
}

/// The label sections of a checked payload of `n` items.
pub fn label_view<'a>(
    payload: &'a [u8],
    h: &ResponseHeader,
    n: usize,
) -> Result<LabelView<'a>, DecodeError> {
    Ok(LabelView {
        u: section(payload, h, label::U, n * quadnmpc_env::NA)?,
        status: section(payload, h, label::STATUS, n)?,
        fallback: checked_section(payload, h, label::FALLBACK, n)?,
        cost: section(payload, h, label::COST, n)?,
        iterations: section(payload, h, label::ITERATIONS, n)?,
    })
}

/// The step rows of block `block` (0: current, 1: terminal) of a checked payload.
pub fn step_view<'a>(
    payload: &'a [u8],
    h: &ResponseHeader,
    block: usize,
) -> Result<quadnmpc_env::StepView<'a>, DecodeError> {
    use quadnmpc_env::{NA, NCOST, NREWARD};
    let n = h.count as usize;
    let d = h.obs_dim as usize;
    let o = block * Section::TERMINAL;
    Ok(quadnmpc_env::StepView {
        obs: section(payload, h, o + Section::OBS, n * d)?,
        states: section(payload, h, o + Section::STATE, n * 12)?,
        refs: section(payload, h, o + Section::REFERENCE, n * 12)?,
        rewards: section(payload, h, o + Section::REWARD, n)?,
        reward_terms: section(payload, h, o + Section::REWARD_TERMS, n * NREWARD)?,
        terminated: checked_section(payload, h, o + Section::TERMINATED, n)?,
        truncated: checked_section(payload, h, o + Section::TRUNCATED, n)?,
        times: section(payload, h, o + Section::TIME, n)?,
        steps: section(payload, h, o + Section::STEP, n)?,
        costs: section(payload, h, o + Section::COST, n * NCOST)?,
        inputs: section(payload, h, o + Section::INPUT, n * NA)?,
        reasons: checked_section(payload, h, o + Section::REASON, n)?,
    })
}

/// Write the rows of `v` into block `block` of a payload laid out by `layout`.
pub fn write_step_rows(
    out: &mut [u8],
    layout: &Layout,
    block: usize,
    v: &quadnmpc_env::StepView<'_>,
) {
    let o = block * Section::TERMINAL;
    let mut put = |index: usize, bytes: &[u8]| out[layout.range(o + index)].copy_from_slice(bytes);
    put(Section::OBS, bytemuck::cast_slice(v.obs));
    put(Section::STATE, bytemuck::cast_slice(v.states));
    put(Section::REFERENCE, bytemuck::cast_slice(v.refs));
    put(Section::REWARD, bytemuck::cast_slice(v.rewards));
    put(Section::REWARD_TERMS, bytemuck::cast_slice(v.reward_terms));
    put(Section::TERMINATED, bytemuck::cast_slice(v.terminated));
    put(Section::TRUNCATED, bytemuck::cast_slice(v.truncated));
    put(Section::TIME, bytemuck::cast_slice(v.times));
    put(Section::STEP, bytemuck::cast_slice(v.steps));
    put(Section::COST, bytemuck::cast_slice(v.costs));
    put(Section::INPUT, bytemuck::cast_slice(v.inputs));
    put(Section::REASON, bytemuck::cast_slice(v.reasons));
}

/// The sections of blocks `0..blocks` of a step payload laid out by `layout`, as writable rows
/// (for [`quadnmpc_env::BatchEnv::step_into`]); `None` if a section is misaligned for its type
/// or holds bytes that are not a valid `bool` / done reason (a loaned payload is zeroed).
pub fn step_rows_mut<'a>(
    out: &'a mut [u8],
    layout: &Layout,
    blocks: usize,
) -> Option<Vec<quadnmpc_env::StepRowsMut<'a>>> {
    use bytemuck::{checked::try_cast_slice_mut as checked, try_cast_slice_mut as pod};
    let mut wanted: Vec<usize> = (0..blocks * Section::TERMINAL).collect();
    wanted.sort_by_key(|&i| layout.sections[i][0]);
    let mut parts: Vec<Option<&'a mut [u8]>> = (0..NSECTIONS).map(|_| None).collect();
    let (mut rest, mut at) = (out, 0usize);
    for i in wanted {
        let r = layout.range(i);
        let (_, tail) = std::mem::take(&mut rest).split_at_mut_checked(r.start.checked_sub(at)?)?;
        let (part, tail) = tail.split_at_mut_checked(r.len())?;
        parts[i] = Some(part);
        (rest, at) = (tail, r.end);
    }
    let mut take = |i: usize| parts[i].take();
    (0..blocks)
        .map(|b| {
            let o = b * Section::TERMINAL;
            Some(quadnmpc_env::StepRowsMut {
                obs: pod(take(o + Section::OBS)?).ok()?,
                states: pod(take(o + Section::STATE)?).ok()?,
                refs: pod(take(o + Section::REFERENCE)?).ok()?,
                rewards: pod(take(o + Section::REWARD)?).ok()?,
                reward_terms: pod(take(o + Section::REWARD_TERMS)?).ok()?,
                terminated: checked(take(o + Section::TERMINATED)?).ok()?,
                truncated: checked(take(o + Section::TRUNCATED)?).ok()?,
                times: pod(take(o + Section::TIME)?).ok()?,
                steps: pod(take(o + Section::STEP)?).ok()?,
                costs: pod(take(o + Section::COST)?).ok()?,
                inputs: pod(take(o + Section::INPUT)?).ok()?,
                reasons: checked(take(o + Section::REASON)?).ok()?,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_plant_error_has_its_own_status_through_every_crate() {
        let plant = [
            (
                PlantError::InvalidParameter {
                    name: "mass",
                    value: -1.0,
                    reason: "must be > 0",
                },
                Status::InvalidParameter,
            ),
            (
                PlantError::Shape {
                    name: "x",
                    expected: "[12]".into(),
                    got: "[3]".into(),
                },
                Status::Shape,
            ),
            (
                PlantError::NonFinite {
                    name: "u",
                    index: 2,
                },
                Status::NonFinite,
            ),
            (
                PlantError::Obstacle {
                    field: "obstacles[0].radius".into(),
                    value: -1.0,
                    reason: "must be finite and > 0",
                },
                Status::InvalidParameter,
            ),
            (
                PlantError::Obstacle {
                    field: "obstacles[0].center".into(),
                    value: f64::NAN,
                    reason: "must be finite",
                },
                Status::NonFinite,
            ),
            // Both were an invalid-parameter status over shared memory, unlike in process.
            (
                PlantError::InvalidReference("unknown task `loop`".into()),
                Status::InvalidReference,
            ),
            (
                PlantError::Controller("nmpc at t = 0 s: failed".into()),
                Status::Controller,
            ),
        ];
        for (e, status) in plant {
            assert_eq!(Status::of_plant(&e), status, "{e}");
            assert_eq!(Status::of_env(&EnvError::Plant(e.clone())), status, "{e}");
            assert_eq!(Status::of_nmpc(&NmpcError::Plant(e.clone())), status, "{e}");
            // The status survives the wire.
            assert_eq!(Status::from_code(status as u16), status);
        }
        assert_eq!(
            Status::of_env(&EnvError::State("before reset()")),
            Status::State
        );
        assert_eq!(
            Status::of_nmpc(&NmpcError::QpSetup("x".into())),
            Status::Controller
        );
    }

    #[test]
    fn headers_have_no_padding_and_keep_sections_aligned() {
        assert_eq!(REQUEST_HEADER_LEN, 64);
        assert_eq!(RESPONSE_HEADER_LEN % ALIGN, 0);
        let l = Layout::step(3, 18, true, true);
        for (i, &[o, len]) in l.sections.iter().enumerate() {
            if len > 0 {
                assert_eq!(o as usize % ALIGN, 0, "section {i}");
            }
        }
        assert_eq!(l.range(Section::EXPERT).len(), 3 * 4 * 4);
    }

    #[test]
    fn step_rows_mut_splits_an_aligned_payload_and_refuses_bad_flags() {
        let (n, d) = (3, 18);
        let l = Layout::step(n, d, true, false);
        let mut words = vec![0u64; l.len.div_ceil(8)];
        let out = &mut bytemuck::cast_slice_mut::<u64, u8>(&mut words)[..l.len];
        let rows = step_rows_mut(out, &l, 2).expect("aligned, zeroed payload");
        assert_eq!(rows.len(), 2);
        for r in &rows {
            assert!(r.view().has_rows(n, d));
        }
        drop(rows);
        // A byte that is not a bool in a terminal flag section: no rows (the copying path).
        let t = l.range(Section::TERMINAL + Section::TERMINATED).start;
        out[t] = 2;
        assert!(step_rows_mut(out, &l, 2).is_none());
        assert_eq!(step_rows_mut(out, &l, 1).map(|r| r.len()), Some(1));
        // Misaligned (shifted by one byte): no rows.
        let l2 = Layout::step(n, d, false, false);
        let shifted = &mut bytemuck::cast_slice_mut::<u64, u8>(&mut words)[1..=l2.len];
        assert!(step_rows_mut(shifted, &l2, 1).is_none());
    }

    #[test]
    fn response_header_refuses_sections_outside_the_payload() {
        let l = Layout::step(2, 18, false, false);
        let mut h = ResponseHeader::zeroed();
        h.magic = MAGIC;
        h.version = PROTOCOL_VERSION;
        h.count = 2;
        h.obs_dim = 18;
        h.sections = l.sections;
        let mut payload = vec![0u8; l.len];
        payload[..RESPONSE_HEADER_LEN].copy_from_slice(bytemuck::bytes_of(&h));
        assert!(response_header(&payload).is_ok());
        assert!(step_view(&payload, &h, 0).is_ok());
        assert!(response_header(&payload[..l.len - 1]).is_err());
        // A bool byte of 2 is refused.
        payload[l.range(Section::TERMINATED).start] = 2;
        assert_eq!(
            step_view(&payload, &h, 0).unwrap_err(),
            DecodeError::Content(Section::TERMINATED)
        );
        h.version = 99;
        payload[..RESPONSE_HEADER_LEN].copy_from_slice(bytemuck::bytes_of(&h));
        assert_eq!(
            response_header(&payload).unwrap_err(),
            DecodeError::Version { got: 99 }
        );
    }
}
