//! The pipeline's clock, its one owner: can-io's 1 kHz tick, the 100 Hz
//! control cycle every [`TICKS_PER_CYCLE`] ticks, and the chain's budgets
//! (docs/architecture.md, "Timing"). Every process and the lockstep world
//! take these figures from here.
//!
//! ```
//! use tandem_contract::timing::{CYCLE_NS, CYCLE_S, TICK_NS, TICKS_PER_CYCLE};
//! assert_eq!(TICK_NS * TICKS_PER_CYCLE as u64, CYCLE_NS);
//! assert_eq!(CYCLE_NS, 10_000_000); // 100 Hz
//! assert!((CYCLE_S - 0.01).abs() < 1e-15);
//! ```

/// can-io's driver tick, ns (1 kHz): telemetry in, command (re)sent.
pub const TICK_NS: u64 = 1_000_000;
/// The driver tick, s.
pub const TICK_S: f64 = TICK_NS as f64 / 1e9;
/// Ticks per 100 Hz control cycle: every 10th tick starts a cycle.
pub const TICKS_PER_CYCLE: u32 = 10;
/// The control cycle, ns (100 Hz): the period of the chain and its deadline.
pub const CYCLE_NS: u64 = TICK_NS * TICKS_PER_CYCLE as u64;
/// The control cycle, s: the sample time of Z(z), the guard and the WECC.
pub const CYCLE_S: f64 = CYCLE_NS as f64 / 1e9;
/// The 100 Hz deadline, ns: a cycle's command taken by can-io later than
/// this after the cycle's scheduled start missed it.
pub const DEADLINE_NS: u64 = CYCLE_NS;
/// The chain's budget, ns: one driver tick from the cycle's start (can-io
/// writes the command's duty as it arrives, between the ticks).
pub const CHAIN_BUDGET_NS: u64 = TICK_NS;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_seconds_are_the_exact_doubles_of_the_periods() {
        // Z(z) and the guard are discretized with CYCLE_S: it must be the
        // double nearest to 10 ms, the same as the literal.
        assert_eq!(CYCLE_S, 0.01);
        assert_eq!(TICK_S, 0.001);
        assert_eq!(DEADLINE_NS, 10 * TICK_NS);
    }
}
