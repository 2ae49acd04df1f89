//! Connect and disconnect `K` clients in a row against a running server; prints timings.
use std::time::{Duration, Instant};
fn main() {
    let server = std::env::args().nth(1).unwrap();
    let k: usize = std::env::args().nth(2).map_or(10, |v| v.parse().unwrap());
    let t = Instant::now();
    for i in 0..k {
        let t0 = Instant::now();
        let c = quadnmpc_server::Client::connect(&server, Duration::from_secs(5));
        if let Err(e) = &c {
            println!("cycle {i}: {e}");
            return;
        }
        drop(c);
        if i % 50 == 0 {
            println!("cycle {i}: {:?}", t0.elapsed());
        }
    }
    println!("{k} cycles in {:?}", t.elapsed());
}
