//! `cargo run --release -p quadnmpc-server -- [--name NAME] [--threads K] [--spin-us US]
//! [--cleanup]`: the server for Rust users (Python users run `quadnmpc serve`, the same
//! library). `--spin-us` is how long a service polls after a request before it blocks (400).

use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use quadnmpc_server::{cleanup, serve, ServerConfig};

fn main() {
    let mut cfg = ServerConfig::default();
    let mut args = std::env::args().skip(1);
    let mut clean = false;
    while let Some(a) = args.next() {
        match a.as_str() {
            "--name" => cfg.name = args.next().unwrap_or_default(),
            "--threads" => {
                cfg.threads = match args.next().and_then(|v| v.parse().ok()) {
                    Some(k) => k,
                    None => exit("--threads needs a number"),
                }
            }
            "--spin-us" => {
                cfg.spin = match args.next().and_then(|v| v.parse().ok()) {
                    Some(us) => std::time::Duration::from_micros(us),
                    None => exit("--spin-us needs a number of microseconds"),
                }
            }
            "--cleanup" => clean = true,
            "-h" | "--help" => {
                println!(
                    "usage: quadnmpc-server [--name NAME] [--threads K] [--spin-us US] [--cleanup]"
                );
                return;
            }
            other => exit(&format!("unknown argument `{other}`")),
        }
    }
    if clean {
        let (done, failed) = cleanup();
        println!("removed the resources of {done} dead iceoryx2 nodes ({failed} failed)");
        return;
    }
    let name = cfg.name.clone();
    let ready = move || eprintln!("quadnmpc server `{name}` ready");
    if let Err(e) = serve(&cfg, Arc::new(AtomicBool::new(false)), ready) {
        exit(&e.to_string());
    }
}

fn exit(message: &str) -> ! {
    eprintln!("quadnmpc-server: {message}");
    std::process::exit(2)
}
