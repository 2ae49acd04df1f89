//! Time `n`-env steps through a running server against the same steps in process:
//! `cargo run --release -p quadnmpc-server --example step_timing NAME N`.
use std::time::{Duration, Instant};

use quadnmpc_env::{BatchEnv, EnvConfig};
use quadnmpc_server::remote::Session;

fn main() {
    let server = std::env::args().nth(1).expect("server name");
    let n: usize = std::env::args()
        .nth(2)
        .map_or(1024, |v| v.parse().expect("n"));
    let c = quadnmpc_server::Client::connect(&server, Duration::from_secs(5)).expect("connect");
    let session = Session::open(c, &EnvConfig::default(), n).expect("open");
    session.reset(None, &[]).expect("reset");
    let actions = vec![0f32; n * 4];
    let mut local = BatchEnv::new(EnvConfig::default(), n).expect("env");
    local.reset(None).expect("reset");
    let slice = Duration::from_millis(200);
    let (mut shm_all, mut loc_all) = (Vec::new(), Vec::new());
    for round in 0..15 {
        let t = Instant::now();
        let mut k = 0;
        while t.elapsed() < slice {
            session.step(&actions, None).expect("step");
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
