//! Hang detection: the supervisor's judgement of one service's heartbeat.
//!
//! Every service publishes its `Status` every 100 ms from its own loop, so
//! a status that stops arriving means the loop stopped. can-io's status
//! also carries its 1 kHz `ticks`: a can-io whose status still arrives but
//! whose ticks stand still is not driving the device either. Either for
//! `[supervisor] hang_timeout_ms` is a hang, handled like a death
//! (docs/services.md, "Hangs").
//!
//! Before its first status a service has the startup grace instead (the
//! time the run gives a new service to publish its first status, or the
//! hang timeout when that is longer).
use std::time::{Duration, Instant};

use tandem_contract::codes::ServiceId;
use tandem_contract::sample::Status;

/// What the supervisor has heard from one process of a service.
#[derive(Debug, Clone)]
pub struct Liveness {
    /// Whose statuses count.
    id: ServiceId,
    /// When this process was started.
    started: Instant,
    /// CLOCK_MONOTONIC at the start: a status stamped before it was
    /// published by an earlier process of the service.
    started_ns: u64,
    /// The last status received, and the last one that showed progress.
    last_status: Option<Instant>,
    last_progress: Option<Instant>,
    /// can-io's `ticks` in its last status.
    ticks: Option<u64>,
}

/// Why a service is judged hung.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HangKind {
    /// No status since it was started, past the startup grace.
    NoFirstStatus,
    /// Its status stopped arriving.
    Silent,
    /// Its status still arrives, but its 1 kHz `ticks` stand still.
    TicksStuck,
}

/// A hang: what stopped, and how long since the last sign of progress.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Hang {
    pub kind: HangKind,
    pub silent: Duration,
}

impl Hang {
    /// The hang in words: what stopped and for how long.
    pub fn describe(&self) -> String {
        let ms = self.silent.as_millis();
        match self.kind {
            HangKind::NoFirstStatus => format!("no status at all {ms} ms after its start"),
            HangKind::Silent => format!("no status for {ms} ms"),
            HangKind::TicksStuck => {
                format!("its status arrives but its ticks stood still for {ms} ms")
            }
        }
    }
}

impl Liveness {
    /// A process of `id` started at `now` (`now_ns` on CLOCK_MONOTONIC).
    pub fn new(id: ServiceId, now: Instant, now_ns: u64) -> Liveness {
        Liveness {
            id,
            started: now,
            started_ns: now_ns,
            last_status: None,
            last_progress: None,
            ticks: None,
        }
    }

    /// Whether a status of this process has been received.
    pub fn heard(&self) -> bool {
        self.last_status.is_some()
    }

    /// A status received at `at`; statuses of other services and of
    /// earlier processes of this one are ignored.
    pub fn observe(&mut self, s: &Status, at: Instant) {
        if s.service != self.id.code() || s.header.cycle_start_ns < self.started_ns {
            return;
        }
        self.last_status = Some(at);
        let progressed = if self.id == ServiceId::CanIo {
            let moved = self.ticks != Some(s.ticks);
            self.ticks = Some(s.ticks);
            moved
        } else {
            true
        };
        if progressed {
            self.last_progress = Some(at);
        }
    }

    /// The hang at `now`, if there is one: no progress for `timeout` since
    /// the first status, or no first status within `grace` of the start.
    pub fn check(&self, now: Instant, timeout: Duration, grace: Duration) -> Option<Hang> {
        let Some(progress) = self.last_progress else {
            let silent = now.saturating_duration_since(self.started);
            return (silent > grace).then_some(Hang {
                kind: HangKind::NoFirstStatus,
                silent,
            });
        };
        let silent = now.saturating_duration_since(progress);
        if silent <= timeout {
            return None;
        }
        let status_flows = self
            .last_status
            .is_some_and(|t| now.saturating_duration_since(t) <= timeout);
        Some(Hang {
            kind: if status_flows {
                HangKind::TicksStuck
            } else {
                HangKind::Silent
            },
            silent,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_contract::codes::ServiceState;
    use tandem_contract::sample::Header;

    const T: Duration = Duration::from_millis(300);
    const GRACE: Duration = Duration::from_secs(2);

    fn status(id: ServiceId, stamp_ns: u64, ticks: u64) -> Status {
        let mut s = Status::empty(id.code(), ServiceState::Active.code());
        s.header = Header::new(0, stamp_ns);
        s.ticks = ticks;
        s
    }

    fn ms(n: u64) -> Duration {
        Duration::from_millis(n)
    }

    #[test]
    fn a_service_that_stops_publishing_is_hung_after_the_timeout_only() {
        let t0 = Instant::now();
        let mut l = Liveness::new(ServiceId::Wecc, t0, 1_000);
        l.observe(&status(ServiceId::Wecc, 2_000, 0), t0 + ms(100));
        assert!(l.heard());
        assert_eq!(l.check(t0 + ms(400), T, GRACE), None);
        let h = l.check(t0 + ms(450), T, GRACE).expect("hung");
        assert_eq!(h.kind, HangKind::Silent);
        assert_eq!(h.silent, ms(350));
        assert_eq!(h.describe(), "no status for 350 ms");
        // A status in time keeps it alive.
        l.observe(&status(ServiceId::Wecc, 3_000, 0), t0 + ms(420));
        assert_eq!(l.check(t0 + ms(450), T, GRACE), None);
    }

    #[test]
    fn can_io_whose_ticks_stand_still_is_hung_though_its_status_arrives() {
        let t0 = Instant::now();
        let mut l = Liveness::new(ServiceId::CanIo, t0, 0);
        for k in 0..3 {
            l.observe(&status(ServiceId::CanIo, 10 + k, 100 * k), t0 + ms(100 * k));
        }
        // Same ticks from 300 ms on.
        for k in 3..8 {
            l.observe(&status(ServiceId::CanIo, 10 + k, 200), t0 + ms(100 * k));
        }
        let h = l.check(t0 + ms(720), T, GRACE).expect("hung");
        assert_eq!(h.kind, HangKind::TicksStuck);
        assert_eq!(h.silent, ms(520));
        assert!(h.describe().contains("ticks stood still for 520 ms"));
        // A chain service's counters may rest (no input): only its status counts.
        let mut w = Liveness::new(ServiceId::Wecc, t0, 0);
        for k in 0..8 {
            w.observe(&status(ServiceId::Wecc, 10 + k, 0), t0 + ms(100 * k));
        }
        assert_eq!(w.check(t0 + ms(720), T, GRACE), None);
    }

    #[test]
    fn before_its_first_status_a_service_has_the_startup_grace() {
        let t0 = Instant::now();
        let l = Liveness::new(ServiceId::Trajectory, t0, 5_000);
        assert!(!l.heard());
        assert_eq!(l.check(t0 + ms(1_900), T, GRACE), None);
        let h = l.check(t0 + ms(2_100), T, GRACE).expect("hung");
        assert_eq!(h.kind, HangKind::NoFirstStatus);
        assert!(h.describe().contains("no status at all 2100 ms"));
    }

    #[test]
    fn statuses_of_others_and_of_an_earlier_process_do_not_count() {
        let t0 = Instant::now();
        let mut l = Liveness::new(ServiceId::Wecc, t0, 5_000);
        l.observe(&status(ServiceId::Impedance, 6_000, 0), t0 + ms(10));
        l.observe(&status(ServiceId::Wecc, 4_999, 0), t0 + ms(10));
        assert!(!l.heard());
        l.observe(&status(ServiceId::Wecc, 5_000, 0), t0 + ms(20));
        assert!(l.heard());
    }
}
