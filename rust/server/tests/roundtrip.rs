//! A server in a thread, a client in the test: sessions step exactly as an in-process batch.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use quadnmpc_env::{AutoresetMode, BatchEnv, EnvConfig};
use quadnmpc_server::client::Target;
use quadnmpc_server::protocol::{self, ExpertId, Op, RequestHeader, Status};
use quadnmpc_server::remote::Session;
use quadnmpc_server::{Client, ClientError, ServerConfig};

struct Running {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Drop for Running {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            t.join().unwrap();
        }
    }
}

fn start(name: &str) -> Running {
    let stop = Arc::new(AtomicBool::new(false));
    let (tx, rx) = std::sync::mpsc::channel();
    let cfg = ServerConfig {
        name: name.into(),
        threads: 1,
        ..Default::default()
    };
    let s = stop.clone();
    let thread = std::thread::spawn(move || {
        quadnmpc_server::serve(&cfg, s, || tx.send(()).unwrap()).unwrap();
    });
    rx.recv_timeout(Duration::from_secs(10)).unwrap();
    Running {
        stop,
        thread: Some(thread),
    }
}

#[test]
fn a_session_steps_as_the_in_process_batch_bit_for_bit() {
    let _server = start(&format!("test-rt-{}", std::process::id()));
    let c = Client::connect(
        &format!("test-rt-{}", std::process::id()),
        Duration::from_secs(5),
    )
    .unwrap();
    let mut cfg = EnvConfig {
        autoreset: AutoresetMode::SameStep,
        max_episode_steps: Some(40),
        ..Default::default()
    };
    cfg.init.randomize = true;
    let n = 5;
    let session = Session::open(c, &cfg, n).unwrap();
    assert_eq!(session.info().config, cfg);
    let mut local = BatchEnv::new(cfg, n).unwrap();
    let seeds: Vec<[u64; 2]> = (0..n as u64).map(|i| [i, 100 + i]).collect();
    let r = session.reset(None, &seeds).unwrap();
    for i in 0..n {
        local.seed_env(i, 100 + i as u64).unwrap();
    }
    local.reset(None).unwrap();
    let v = protocol::step_view(r.payload(), r.header(), 0).unwrap();
    assert_eq!(v.obs, local.observations());
    drop(r);
    let mut ends = 0;
    for k in 0..100 {
        let actions: Vec<f32> = (0..n * 4)
            .map(|j| ((k * 7 + j) % 5) as f32 * 0.05 - 0.1)
            .collect();
        let r = session.step(&actions, Some(ExpertId::Pid)).unwrap();
        assert_eq!(r.header().expert_id(), Some(ExpertId::Pid));
        local.step(&actions).unwrap();
        let v = protocol::step_view(r.payload(), r.header(), 0).unwrap();
        let l = local.current().view();
        assert_eq!(v.obs, l.obs);
        assert_eq!(v.rewards, l.rewards);
        assert_eq!(v.states, l.states);
        assert_eq!(v.reasons, l.reasons);
        assert_eq!(v.terminated, l.terminated);
        if let Some(t) = local.terminal() {
            let tv = protocol::step_view(r.payload(), r.header(), 1).unwrap();
            assert_eq!(tv.obs, t.view().obs);
            let tv = t.view();
            ends += (0..n)
                .filter(|&i| tv.terminated[i] || tv.truncated[i])
                .count();
        }
    }
    assert!(
        ends >= n,
        "every env should have ended an episode in 100 steps of 40 at most"
    );
}

#[test]
fn bad_requests_are_refused_and_the_session_keeps_working() {
    let name = format!("test-bad-{}", std::process::id());
    let _server = start(&name);
    let session = Session::open(
        Client::connect(&name, Duration::from_secs(5)).unwrap(),
        &EnvConfig::default(),
        2,
    )
    .unwrap();
    let c = session.client();
    let refused = |h: RequestHeader, body: &[u8]| match c.request_parts(Target::Step, h, &[body]) {
        Err(ClientError::Refused { status, message }) => (status, message),
        Ok(_) => panic!("accepted"),
        Err(e) => panic!("{e}"),
    };
    let mut h = RequestHeader::new(Op::Step);
    h.session = session.id();
    assert_eq!(refused(h, &[0; 8]).0, Status::Shape);
    assert_eq!(
        refused(h, bytemuck::cast_slice(&[0f32; 8])).0,
        Status::State
    );
    session.reset(None, &[]).unwrap();
    match session.reset(Some(&[true]), &[]) {
        Err(ClientError::Refused { status, .. }) => assert_eq!(status, Status::Shape),
        _ => panic!("a mask of 1 value for 2 envs must be refused"),
    }
    let nan = [f32::NAN; 8];
    assert_eq!(refused(h, bytemuck::cast_slice(&nan)).0, Status::NonFinite);
    let mut other = h;
    other.session = session.id() + 99;
    assert_eq!(
        refused(other, bytemuck::cast_slice(&[0f32; 8])).0,
        Status::UnknownSession
    );
    let mut op = h;
    op.op = 77;
    assert_eq!(refused(op, &[]).0, Status::BadRequest);
    let mut o = RequestHeader::new(Op::Open);
    o.count = 1 << 30;
    let (status, message) = refused(o, b"{}");
    assert_eq!(status, Status::Limit, "{message}");
    // Still serving.
    session.step(&[0f32; 8], None).unwrap();
    let mut local = BatchEnv::new(EnvConfig::default(), 2).unwrap();
    local.reset(None).unwrap();
    local.step(&[0f32; 8]).unwrap();
    let (reply, phase) = session.phase(1).unwrap();
    assert_eq!(phase, local.phase(1).unwrap());
    let v = protocol::step_view(reply.payload(), reply.header(), 0).unwrap();
    assert_eq!(
        v.obs,
        local.observations(),
        "a call carries the current rows"
    );
    drop(reply);
    session.close().unwrap();
}
