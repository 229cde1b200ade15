//! The state of one interface as the socket's results reveal it: pure, so
//! that every wire fault is unit tested without a CAN-capable kernel.
use tandem_h3::{BusError, BusHealth, BusState, WireCounters};

use crate::errframe::{decode_error_frame, state_from_counters};

/// What a socket's results, error frames and drop counter say about the
/// interface. [`crate::SocketCanBus`] feeds it; [`Link::health`] is the
/// bus's health.
#[derive(Debug, Clone, Default)]
pub struct Link {
    /// No socket: the interface vanished (ENODEV) and is looked for again.
    pub gone: bool,
    /// The link is down (ENETDOWN seen, or the flags say so).
    pub down: bool,
    /// The controller state from error frames (never Down).
    ctrl: Ctrl,
    tec: u8,
    rec: u8,
    tx_dropped: u64,
    rx_overruns: u64,
    /// The socket's last `SO_RXQ_OVFL` value (cumulative per socket).
    ovfl_seen: u32,
    pub wire: WireCounters,
}

/// [`BusState`] without Down, defaulting to error-active.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
struct Ctrl(u8);

impl Ctrl {
    fn get(self) -> BusState {
        match self.0 {
            1 => BusState::ErrorWarning,
            2 => BusState::ErrorPassive,
            3 => BusState::BusOff,
            _ => BusState::Ok,
        }
    }

    fn set(s: BusState) -> Ctrl {
        Ctrl(match s {
            BusState::ErrorWarning => 1,
            BusState::ErrorPassive => 2,
            BusState::BusOff => 3,
            BusState::Ok | BusState::Down => 0,
        })
    }
}

impl Link {
    /// The controller left the bus: `send` is refused until it is back.
    pub fn bus_off(&self) -> bool {
        self.ctrl.get() == BusState::BusOff
    }

    /// A write went through: the kernel refuses writes to a down
    /// interface, so the link is up.
    pub fn sent(&mut self) {
        self.up();
    }

    /// A write failed with `errno`: what `send` reports.
    pub fn send_failed(&mut self, errno: i32) -> BusError {
        match errno {
            libc::EAGAIN | libc::ENOBUFS => {
                self.tx_dropped += 1;
                BusError::TxQueueFull
            }
            libc::ENETDOWN => {
                self.down = true;
                BusError::Down
            }
            libc::ENODEV | libc::ENXIO => {
                self.vanished();
                BusError::Down
            }
            e => BusError::Io(e),
        }
    }

    /// A read failed with `errno` (not EAGAIN).
    pub fn recv_failed(&mut self, errno: i32) {
        match errno {
            libc::ENETDOWN => self.down = true,
            libc::ENODEV | libc::ENXIO => self.vanished(),
            _ => {}
        }
    }

    /// The interface is gone: the socket is closed and opened again later.
    pub fn vanished(&mut self) {
        self.gone = true;
        self.down = true;
        self.ovfl_seen = 0;
    }

    /// A new socket on the interface (after it vanished).
    pub fn reopened(&mut self) {
        self.gone = false;
    }

    /// The interface reads up (flags), or a data frame arrived.
    pub fn up(&mut self) {
        if self.down {
            self.down = false;
            // A CAN interface that comes up starts error-active.
            self.ctrl = Ctrl::default();
            self.tec = 0;
            self.rec = 0;
        }
    }

    /// A data frame arrived: the link is up, and a bus-off controller is
    /// evidently back on the bus.
    pub fn frame_received(&mut self) {
        self.up();
        if self.bus_off() {
            self.ctrl = Ctrl::default();
        }
    }

    /// A frame that is not a classic standard data frame: ignored, counted.
    pub fn malformed(&mut self) {
        self.wire.malformed += 1;
    }

    /// The per-tick read budget ran out (counted once per tick by the caller).
    pub fn budget_exhausted(&mut self) {
        self.wire.rx_budget_exhausted += 1;
    }

    /// An error frame (`can_id` with `CAN_ERR_FLAG`).
    pub fn error_frame(&mut self, can_id: u32, data: &[u8; 8]) {
        let Some(e) = decode_error_frame(can_id, data) else {
            return;
        };
        if e.problem {
            self.wire.error_frames += 1;
        }
        if e.rx_overflow {
            self.rx_overruns += 1;
        }
        if let Some((tec, rec)) = e.counters {
            self.tec = tec;
            self.rec = rec;
        }
        match e.state {
            Some(s) => self.ctrl = Ctrl::set(s),
            // Counters alone move warning/passive, never out of bus-off.
            None if e.counters.is_some() && !self.bus_off() => {
                self.ctrl = Ctrl::set(state_from_counters(self.tec, self.rec));
            }
            None => {}
        }
    }

    /// The kernel's drop counter of the socket (`SO_RXQ_OVFL`), cumulative.
    pub fn rxq_ovfl(&mut self, v: u32) {
        self.rx_overruns += u64::from(v.wrapping_sub(self.ovfl_seen));
        self.ovfl_seen = v;
    }

    pub fn health(&self) -> BusHealth {
        BusHealth {
            state: if self.gone || self.down {
                BusState::Down
            } else {
                self.ctrl.get()
            },
            tx_error_count: u16::from(self.tec),
            rx_error_count: u16::from(self.rec),
            tx_dropped: self.tx_dropped,
            rx_overruns: self.rx_overruns,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::errframe::{CAN_ERR_FLAG, class, crtl};

    fn err(l: &mut Link, bits: u32, data: [u8; 8]) {
        l.error_frame(CAN_ERR_FLAG | bits, &data);
    }

    #[test]
    fn interface_down_on_send_or_recv_and_back_up() {
        let mut l = Link::default();
        assert_eq!(l.send_failed(libc::ENETDOWN), BusError::Down);
        assert_eq!(l.health().state, BusState::Down);
        l.sent();
        assert_eq!(l.health().state, BusState::Ok);
        l.recv_failed(libc::ENETDOWN);
        assert_eq!(l.health().state, BusState::Down);
        l.up();
        assert!(l.health().is_ok());
    }

    #[test]
    fn a_vanished_interface_is_down_until_reopened_and_seen_up() {
        let mut l = Link::default();
        l.rxq_ovfl(7);
        l.recv_failed(libc::ENODEV);
        assert!(l.gone);
        assert_eq!(l.health().state, BusState::Down);
        l.reopened();
        assert_eq!(l.health().state, BusState::Down, "not yet seen up");
        l.up();
        assert!(l.health().is_ok());
        // A new socket counts drops from 0: nothing is counted twice.
        l.rxq_ovfl(2);
        assert_eq!(l.health().rx_overruns, 9);
        assert_eq!(l.send_failed(libc::ENXIO), BusError::Down);
        assert!(l.gone);
    }

    #[test]
    fn a_full_queue_is_counted_and_reported_not_waited_on() {
        let mut l = Link::default();
        assert_eq!(l.send_failed(libc::ENOBUFS), BusError::TxQueueFull);
        assert_eq!(l.send_failed(libc::EAGAIN), BusError::TxQueueFull);
        assert_eq!(l.health().tx_dropped, 2);
        assert!(l.health().is_ok(), "the bus itself is fine");
        assert_eq!(l.send_failed(libc::EPERM), BusError::Io(libc::EPERM));
    }

    #[test]
    fn bus_off_refuses_sends_until_restarted_or_a_frame_arrives() {
        let mut l = Link::default();
        err(&mut l, class::BUSOFF, [0; 8]);
        assert!(l.bus_off());
        assert_eq!(l.health().state, BusState::BusOff);
        assert_eq!(l.wire.error_frames, 1);
        // Counters alone cannot lift bus-off.
        err(&mut l, class::CNT, [0, 0, 0, 0, 0, 0, 0, 0]);
        assert!(l.bus_off());
        err(&mut l, class::RESTARTED, [0; 8]);
        assert!(!l.bus_off());
        assert!(l.health().is_ok());
        assert_eq!(
            l.wire.error_frames, 1,
            "counters and the restart notice are no problem"
        );
        err(&mut l, class::BUSOFF, [0; 8]);
        l.frame_received();
        assert!(l.health().is_ok());
    }

    #[test]
    fn warning_and_passive_follow_the_controller_and_its_counters() {
        let mut l = Link::default();
        err(
            &mut l,
            class::CRTL | class::CNT,
            [0, crtl::TX_PASSIVE, 0, 0, 0, 0, 130, 4],
        );
        let h = l.health();
        assert_eq!(h.state, BusState::ErrorPassive);
        assert_eq!((h.tx_error_count, h.rx_error_count), (130, 4));
        // Counters falling below the warning limit bring it back.
        err(&mut l, class::PROT | class::CNT, [0, 0, 0, 0, 0, 0, 100, 0]);
        assert_eq!(l.health().state, BusState::ErrorWarning);
        err(&mut l, class::PROT | class::CNT, [0, 0, 0, 0, 0, 0, 10, 0]);
        assert_eq!(l.health().state, BusState::Ok);
        err(&mut l, class::CRTL, [0, crtl::RX_WARNING, 0, 0, 0, 0, 0, 0]);
        assert_eq!(l.health().state, BusState::ErrorWarning);
        err(&mut l, class::CRTL, [0, crtl::ACTIVE, 0, 0, 0, 0, 0, 0]);
        assert_eq!(l.health().state, BusState::Ok);
    }

    #[test]
    fn drops_come_from_the_kernel_counter_and_controller_overflows() {
        let mut l = Link::default();
        l.rxq_ovfl(0);
        l.rxq_ovfl(5);
        l.rxq_ovfl(5);
        err(
            &mut l,
            class::CRTL,
            [0, crtl::RX_OVERFLOW, 0, 0, 0, 0, 0, 0],
        );
        assert_eq!(l.health().rx_overruns, 6);
        // The kernel's u32 wraps.
        l.rxq_ovfl(u32::MAX);
        l.rxq_ovfl(1);
        assert_eq!(l.health().rx_overruns, 6 + (u32::MAX as u64 - 5) + 2);
    }

    #[test]
    fn a_link_that_comes_up_starts_error_active() {
        let mut l = Link::default();
        err(&mut l, class::CRTL, [0, crtl::TX_PASSIVE, 0, 0, 0, 0, 0, 0]);
        l.send_failed(libc::ENETDOWN);
        l.sent();
        assert!(l.health().is_ok());
    }
}
