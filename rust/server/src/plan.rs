//! What a processed request becomes: a [`Plan`] (the response's header, its layout and what to
//! write) or a [`Failure`] (a status and a message). [`crate::sessions`] and [`crate::label`]
//! make them; the transport loans a sample of `Plan::len` bytes and has it written.

use quadnmpc_env::{EnvError, NA};
use quadnmpc_nmpc::NmpcError;

use crate::protocol::{
    self, label as lsec, Layout, RequestHeader, ResponseHeader, Section, Status,
};

/// A failed request: its status and message.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Failure {
    /// Why.
    pub status: Status,
    /// What, for a person.
    pub message: String,
}

impl Failure {
    pub(crate) fn new(status: Status, message: impl Into<String>) -> Self {
        Self {
            status,
            message: message.into(),
        }
    }
}

pub(crate) fn bad(message: impl Into<String>) -> Failure {
    Failure::new(Status::BadRequest, message)
}

impl From<EnvError> for Failure {
    fn from(e: EnvError) -> Self {
        Self::new(Status::of_env(&e), e.to_string())
    }
}

impl From<NmpcError> for Failure {
    fn from(e: NmpcError) -> Self {
        Self::new(Status::of_nmpc(&e), e.to_string())
    }
}

pub(crate) type Result<T> = std::result::Result<T, Failure>;

/// What the response of a processed request holds.
#[derive(Debug, Clone)]
pub enum Content {
    /// Only the body bytes.
    Body(Vec<u8>),
    /// The step payload of a session (and a body).
    Step {
        /// Session id.
        session: u64,
        /// Include the terminal rows.
        terminal: bool,
        /// Expert code whose last actions to include.
        expert: Option<u64>,
        /// Checked actions of a step still to take: [`Sessions::write`] steps the envs straight
        /// into the response (`BatchEnv::step_into`), so the rows are written once, in parallel.
        pending: Option<Vec<f32>>,
        /// Body bytes.
        body: Vec<u8>,
    },
    /// Label results (computed already).
    Label(LabelResult),
}

/// A processed request: the header and layout of its response and what to write.
#[derive(Debug, Clone)]
pub struct Plan {
    /// The response header (sections filled in).
    pub header: ResponseHeader,
    /// Section layout; `layout.len` is the payload size.
    pub layout: Layout,
    /// What goes in the sections.
    pub content: Content,
}

impl Plan {
    pub(crate) fn error(req: Option<&RequestHeader>, f: Failure) -> Self {
        let mut p = Self::body(req, f.message.into_bytes());
        p.header.status = f.status as u16;
        p
    }

    pub(crate) fn body(req: Option<&RequestHeader>, body: Vec<u8>) -> Self {
        let mut layout = Layout::default();
        layout.add(Section::BODY, body.len());
        Self::with(req, layout, Content::Body(body))
    }

    pub(crate) fn with(req: Option<&RequestHeader>, layout: Layout, content: Content) -> Self {
        let mut header: ResponseHeader = bytemuck::Zeroable::zeroed();
        header.magic = protocol::MAGIC;
        header.version = protocol::PROTOCOL_VERSION;
        if let Some(r) = req {
            header.op = r.op;
            header.seq = r.seq;
            header.session = r.session;
        }
        header.sections = layout.sections;
        Self {
            header,
            layout,
            content,
        }
    }

    /// Payload size [bytes].
    pub fn len(&self) -> usize {
        self.layout.len
    }

    /// True for a header-only payload (never: every response has a header).
    pub fn is_empty(&self) -> bool {
        self.layout.len == 0
    }

    /// The status of the plan.
    pub fn status(&self) -> Status {
        Status::from_code(self.header.status)
    }
}

/// The outputs of a label request.
#[derive(Debug, Clone, Default)]
pub struct LabelResult {
    pub(crate) u: Vec<f64>,
    pub(crate) status: Vec<u8>,
    pub(crate) fallback: Vec<bool>,
    pub(crate) cost: Vec<f64>,
    pub(crate) iterations: Vec<u32>,
}

impl LabelResult {
    pub(crate) fn plan(self, h: &RequestHeader) -> Plan {
        let n = self.cost.len();
        let mut layout = Layout::default();
        layout.add(lsec::U, n * NA * 8);
        layout.add(lsec::STATUS, n);
        layout.add(lsec::FALLBACK, n);
        layout.add(lsec::COST, n * 8);
        layout.add(lsec::ITERATIONS, n * 4);
        let mut p = Plan::with(Some(h), layout, Content::Label(self));
        p.header.count = n as u32;
        p
    }

    pub(crate) fn write(&self, out: &mut [u8], l: &Layout) {
        out[l.range(lsec::U)].copy_from_slice(bytemuck::cast_slice(&self.u));
        out[l.range(lsec::STATUS)].copy_from_slice(&self.status);
        out[l.range(lsec::FALLBACK)].copy_from_slice(bytemuck::cast_slice(&self.fallback));
        out[l.range(lsec::COST)].copy_from_slice(bytemuck::cast_slice(&self.cost));
        out[l.range(lsec::ITERATIONS)].copy_from_slice(bytemuck::cast_slice(&self.iterations));
    }
}
