//! Pieces shared by the examples (`mod common;` in each; Cargo does not build this folder as an
//! example of its own).

use quadnmpc_nmpc::TransientWeights;

/// Transient weights as the tuned preset had them before their recovery deadline: no deadline,
/// hold 2 s (the ablation rows "without the deadline").
pub fn without_deadline(tw: TransientWeights) -> TransientWeights {
    TransientWeights {
        deadline: None,
        hold: 2.0,
        ..tw
    }
}
