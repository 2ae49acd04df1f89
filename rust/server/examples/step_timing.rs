//! Time `n`-env steps through a running server against the same steps in process:
//! `cargo run --release -p quadnmpc-server --example step_timing NAME N`.
use std::time::{Duration, Instant};

use quadnmpc_env::{BatchEnv, EnvConfig};
use quadnmpc_server::client::Target;
use quadnmpc_server::protocol::{Op, RequestHeader};

fn main() {
    let server = std::env::args().nth(1).expect("server name");
    let n: usize = std::env::args()
        .nth(2)
        .map_or(1024, |v| v.parse().expect("n"));
    let c = quadnmpc_server::Client::connect(&server, Duration::from_secs(5)).expect("connect");
    let mut h = RequestHeader::new(Op::Open);
    h.count = n as u32;
    let cfg = serde_json::to_vec(&EnvConfig::default()).expect("config");
    let session = c
        .request(Target::Step, h, &[&cfg])
        .expect("open")
        .header()
        .session;
    let mut reset = RequestHeader::new(Op::Reset);
    reset.session = session;
    c.request(Target::Step, reset, &[]).expect("reset");
    let actions = vec![0f32; n * 4];
    let mut step = RequestHeader::new(Op::Step);
    step.session = session;
    let mut local = BatchEnv::new(EnvConfig::default(), n).expect("env");
    local.reset(None).expect("reset");
    let slice = Duration::from_millis(200);
    let (mut shm_all, mut loc_all) = (Vec::new(), Vec::new());
    for round in 0..15 {
        let t = Instant::now();
        let mut k = 0;
        while t.elapsed() < slice {
            c.request(Target::Step, step, &[bytemuck::cast_slice(&actions)])
                .expect("step");
            k += 1;
        }
        let shm = t.elapsed() / k;
        let t = Instant::now();
        let mut k = 0;
        while t.elapsed() < slice {
            local.step(&actions).expect("step");
            k += 1;
        }
        let loc = t.elapsed() / k;
        shm_all.push(shm);
        loc_all.push(loc);
        println!(
            "round {round}: server {shm:?}/step, in process {loc:?}/step, ratio {:.2}",
            loc.as_secs_f64() / shm.as_secs_f64()
        );
    }
    shm_all.sort();
    loc_all.sort();
    let (s, l) = (shm_all[shm_all.len() / 2], loc_all[loc_all.len() / 2]);
    println!(
        "median: server {s:?}/step, in process {l:?}/step, ratio {:.2}",
        l.as_secs_f64() / s.as_secs_f64()
    );
}
