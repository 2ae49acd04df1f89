//! scratch
use quadnmpc_nmpc::{Nmpc, NmpcSettings};
use quadnmpc_plant::sim::{simulate, SimConfig};
use quadnmpc_plant::{Plant, QuadParams, Reference};
fn main() {
    for r in [Reference::Spiral, Reference::Figure8] {
        let mut c = Nmpc::new(NmpcSettings::tuned(), QuadParams::default()).unwrap();
        let res = simulate(&Plant::default(), &mut c, &r, &SimConfig::default()).unwrap();
        let e = res.position_errors();
        let s: Vec<String> = e[8..30].iter().map(|v| format!("{v:.3}")).collect();
        println!("{}: {}", r.name(), s.join(" "));
    }
}
