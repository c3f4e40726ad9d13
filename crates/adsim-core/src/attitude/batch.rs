//! [`quest_pair`](super::quest_pair) over many epochs.
//!
//! **Design decision:** one straight-line scalar kernel per epoch. A struct-of-arrays lane
//! kernel (the same arithmetic per lane, both frames of the sequential rotation formed and
//! selected, bit-identical results) was measured slower on baseline x86-64 (SSE2): 948
//! instructions per epoch with 2 lanes, 1047 with 4, against 701 for the scalar kernel, which
//! the compiler already pairs within one epoch (the lanes' transposition and SSE2's
//! two-operand register copies ate the gain; `git log` of this file has it). Markley's form
//! (see `quest.rs`) took the scalar kernel to 546 instructions; the batch writes each
//! solution straight into its slot (`quest_pair_into`), 498 per epoch (497 since the kernel
//! hands every exit's result to an `emit` closure, which also took `quest_pair` from 557 to 527).

use super::quest::quest_pair_into;
use super::{AttitudeError, AttitudeSolution, Observation};

/// [`quest_pair`](super::quest_pair) over a batch of epochs into the caller's `out` (no
/// allocation): epoch `i`'s result goes to `out[i]`, each epoch on its own (one failing epoch
/// does not stop the others), the same results to the bit as one [`quest_pair`] call per
/// epoch. Solves `min(epochs.len(), out.len())` epochs and returns that count.
///
/// The loop body is the inlined straight-line kernel with no call and no data-dependent trip
/// count, so consecutive epochs overlap in the pipeline; each solution is stored straight
/// into its slot (the general path, for irregular epochs, is out of line).
pub fn quest_batch(
    epochs: &[[Observation; 2]],
    out: &mut [Result<AttitudeSolution, AttitudeError>],
) -> usize {
    let n = epochs.len().min(out.len());
    for (o, e) in out[..n].iter_mut().zip(&epochs[..n]) {
        quest_pair_into(e, o);
    }
    n
}
