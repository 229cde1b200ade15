//! Which operator commands a service has acted on, per sender, and its
//! answers to the latest ones.
//!
//! Sequences are tracked per sending process ([`OperatorCommand::sender`]),
//! so one sender's numbering (or a hostile `seq = u64::MAX`) cannot make a
//! service ignore another's. `EStop` and `SafeStop` are acted on whatever
//! their sequence: stopping twice is harmless, never stopping is not.
//! Fixed size, allocation-free: it runs in the realtime loop.
use tandem_contract::codes::CommandKind;
use tandem_contract::sample::{ACKS, CommandAck, OperatorCommand};

use crate::Reply;

/// Senders remembered at once; the least recently heard is forgotten first.
pub const SENDERS: usize = 16;

#[derive(Debug, Clone, Copy, Default)]
struct Seen {
    sender: u64,
    seq: u64,
    /// Order of the last command heard from it (for forgetting).
    heard: u64,
}

/// The per-sender sequence table and the ack ring of one service.
#[derive(Debug, Clone)]
pub struct CommandLedger {
    seen: [Seen; SENDERS],
    heard: u64,
    acks: [CommandAck; ACKS],
}

impl Default for CommandLedger {
    fn default() -> Self {
        CommandLedger::new()
    }
}

/// Commands that are acted on whatever their sequence.
fn always_acted_on(kind: u8) -> bool {
    kind == CommandKind::EStop.code() || kind == CommandKind::SafeStop.code()
}

impl CommandLedger {
    pub const fn new() -> CommandLedger {
        CommandLedger {
            seen: [Seen {
                sender: 0,
                seq: 0,
                heard: 0,
            }; SENDERS],
            heard: 0,
            acks: [CommandAck::empty(); ACKS],
        }
    }

    /// Notes `c` as already handled without acting on it (a command left
    /// in the topic's history by an earlier run).
    pub fn skip(&mut self, c: &OperatorCommand) {
        self.note(c);
    }

    /// Whether `c` is new: a sequence above the last one of its sender, or
    /// a stop of any sequence. A new command is noted as handled.
    pub fn admit(&mut self, c: &OperatorCommand) -> bool {
        let newer = self.note(c);
        newer || always_acted_on(c.kind)
    }

    /// Records the reply to `c`, newest first.
    pub fn answer(&mut self, c: &OperatorCommand, reply: Reply) {
        self.acks.copy_within(0..ACKS - 1, 1);
        self.acks[0] = CommandAck {
            sender: c.sender,
            seq: c.seq,
            faults: reply.faults,
            kind: c.kind,
            result: reply.result.code(),
            reserved: [0; 2],
        };
    }

    /// The latest answers, newest first (for [`tandem_contract::sample::Status::acks`]).
    pub fn acks(&self) -> [CommandAck; ACKS] {
        self.acks
    }

    /// Raises the sender's sequence to `c.seq`; true when it rose.
    fn note(&mut self, c: &OperatorCommand) -> bool {
        self.heard += 1;
        let heard = self.heard;
        let slot = match self
            .seen
            .iter()
            .position(|s| s.heard != 0 && s.sender == c.sender)
        {
            Some(i) => i,
            None => {
                // The least recently heard (or an empty) slot.
                let i = (0..SENDERS)
                    .min_by_key(|&i| self.seen[i].heard)
                    .unwrap_or(0);
                self.seen[i] = Seen {
                    sender: c.sender,
                    seq: 0,
                    heard,
                };
                let newer = c.seq > 0;
                self.seen[i].seq = c.seq;
                return newer;
            }
        };
        let s = &mut self.seen[slot];
        s.heard = heard;
        if c.seq > s.seq {
            s.seq = c.seq;
            true
        } else {
            false
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_contract::codes::CommandResult;

    fn cmd(kind: CommandKind, sender: u64, seq: u64) -> OperatorCommand {
        OperatorCommand {
            sender,
            ..OperatorCommand::empty(kind.code(), seq, 0)
        }
    }

    #[test]
    fn one_senders_huge_sequence_does_not_silence_another() {
        let mut l = CommandLedger::new();
        assert!(l.admit(&cmd(CommandKind::Resume, 7, u64::MAX)));
        assert!(
            !l.admit(&cmd(CommandKind::Resume, 7, 5)),
            "older of the same sender"
        );
        assert!(
            l.admit(&cmd(CommandKind::Resume, 8, 1)),
            "another sender starts fresh"
        );
        assert!(l.admit(&cmd(CommandKind::Resume, 8, 2)));
        assert!(!l.admit(&cmd(CommandKind::Resume, 8, 2)), "each seq once");
    }

    #[test]
    fn stops_are_acted_on_whatever_their_sequence() {
        let mut l = CommandLedger::new();
        assert!(l.admit(&cmd(CommandKind::SetMode, 7, u64::MAX)));
        assert!(l.admit(&cmd(CommandKind::EStop, 7, 1)));
        assert!(l.admit(&cmd(CommandKind::SafeStop, 7, 0)));
        assert!(!l.admit(&cmd(CommandKind::Resume, 7, 1)));
    }

    #[test]
    fn history_is_skipped_per_sender() {
        let mut l = CommandLedger::new();
        l.skip(&cmd(CommandKind::Resume, 3, 100));
        assert!(!l.admit(&cmd(CommandKind::Resume, 3, 100)));
        assert!(l.admit(&cmd(CommandKind::Resume, 3, 101)));
        assert!(l.admit(&cmd(CommandKind::Resume, 4, 1)));
    }

    #[test]
    fn many_senders_forget_the_least_recent_not_the_active() {
        let mut l = CommandLedger::new();
        assert!(l.admit(&cmd(CommandKind::Resume, 1, 10)));
        for s in 100..100 + SENDERS as u64 * 3 {
            assert!(l.admit(&cmd(CommandKind::Resume, s, 1)));
            // Sender 1 keeps talking: it stays remembered.
            assert!(!l.admit(&cmd(CommandKind::Resume, 1, 10)));
        }
    }

    #[test]
    fn answers_are_kept_newest_first() {
        let mut l = CommandLedger::new();
        for seq in 1..=6 {
            let c = cmd(CommandKind::Resume, 9, seq);
            l.answer(&c, Reply::faults(seq as u32));
        }
        let a = l.acks();
        assert_eq!(a.map(|a| a.seq), [6, 5, 4, 3]);
        assert_eq!(a[0].faults, 6);
        assert_eq!(a[0].result, CommandResult::FaultActive.code());
        assert_eq!(a[0].sender, 9);
    }
}
