//! SocketCAN error frames (`linux/can/error.h`), decoded into bus health.
//!
//! With the error mask set to all classes, the kernel delivers controller
//! events as frames whose `can_id` carries `CAN_ERR_FLAG` plus class bits,
//! with details in the data bytes. This module is pure: it maps the bytes
//! to what the bus backend needs (the controller state, the error
//! counters, a lost receive frame) and is tested with byte vectors of the
//! header.
use tandem_h3::BusState;

/// `can_id` flag of an error frame.
pub const CAN_ERR_FLAG: u32 = 0x2000_0000;
/// `can_id` flag of an extended (29-bit) frame.
pub const CAN_EFF_FLAG: u32 = 0x8000_0000;
/// `can_id` flag of a remote transmission request.
pub const CAN_RTR_FLAG: u32 = 0x4000_0000;
/// Mask of a standard 11-bit identifier.
pub const CAN_SFF_MASK: u32 = 0x0000_07FF;
/// Every error class (the error mask that subscribes to all of them).
pub const CAN_ERR_MASK: u32 = 0x1FFF_FFFF;

/// Error classes, in `can_id` (error.h).
pub mod class {
    pub const TX_TIMEOUT: u32 = 0x0001;
    pub const LOSTARB: u32 = 0x0002;
    /// Controller problem, details in data[1].
    pub const CRTL: u32 = 0x0004;
    /// Protocol violation, details in data[2], data[3].
    pub const PROT: u32 = 0x0008;
    /// Transceiver status, data[4].
    pub const TRX: u32 = 0x0010;
    pub const ACK: u32 = 0x0020;
    pub const BUSOFF: u32 = 0x0040;
    pub const BUSERROR: u32 = 0x0080;
    /// The controller restarted after bus-off.
    pub const RESTARTED: u32 = 0x0100;
    /// data[6] = TX error counter, data[7] = RX error counter.
    pub const CNT: u32 = 0x0200;
}

/// Controller status, data[1] of a `CRTL` error frame (error.h).
pub mod crtl {
    pub const RX_OVERFLOW: u8 = 0x01;
    pub const TX_OVERFLOW: u8 = 0x02;
    pub const RX_WARNING: u8 = 0x04;
    pub const TX_WARNING: u8 = 0x08;
    pub const RX_PASSIVE: u8 = 0x10;
    pub const TX_PASSIVE: u8 = 0x20;
    /// Recovered to error-active.
    pub const ACTIVE: u8 = 0x40;
}

/// What one error frame says.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ErrorEvent {
    /// The controller state it reports, when it reports one (bus-off,
    /// passive, warning, back to active or restarted = [`BusState::Ok`]).
    pub state: Option<BusState>,
    /// Transmit and receive error counters, when the frame carries them.
    pub counters: Option<(u8, u8)>,
    /// The controller lost a received frame (its own FIFO overflowed).
    pub rx_overflow: bool,
    /// The frame signals a problem (anything but lost arbitration, which is
    /// normal on a shared bus, and the recovery notices).
    pub problem: bool,
}

/// Decodes an error frame; `None` when `can_id` is not one.
pub fn decode_error_frame(can_id: u32, data: &[u8; 8]) -> Option<ErrorEvent> {
    if can_id & CAN_ERR_FLAG == 0 {
        return None;
    }
    let c = can_id & CAN_ERR_MASK;
    let mut state = None;
    let mut rx_overflow = false;
    if c & class::CRTL != 0 {
        let d = data[1];
        rx_overflow = d & crtl::RX_OVERFLOW != 0;
        state = if d & (crtl::RX_PASSIVE | crtl::TX_PASSIVE) != 0 {
            Some(BusState::ErrorPassive)
        } else if d & (crtl::RX_WARNING | crtl::TX_WARNING) != 0 {
            Some(BusState::ErrorWarning)
        } else if d & crtl::ACTIVE != 0 {
            Some(BusState::Ok)
        } else {
            None
        };
    }
    if c & class::RESTARTED != 0 {
        state = Some(BusState::Ok);
    }
    // Bus-off wins over anything else the same frame reports.
    if c & class::BUSOFF != 0 {
        state = Some(BusState::BusOff);
    }
    let counters = (c & class::CNT != 0).then_some((data[6], data[7]));
    let recovery_only = c & !(class::RESTARTED | class::CNT | class::CRTL) == 0
        && state == Some(BusState::Ok)
        && !rx_overflow;
    let problem = c & !(class::LOSTARB | class::CNT) != 0 && !recovery_only;
    Some(ErrorEvent {
        state,
        counters,
        rx_overflow,
        problem,
    })
}

/// The controller state an error-counter pair implies (ISO 11898-1:
/// warning above 96, passive above 127, bus-off above 255 transmit errors,
/// which the counter cannot hold, so bus-off comes from its own class).
pub fn state_from_counters(tec: u8, rec: u8) -> BusState {
    let worst = tec.max(rec);
    if worst > 127 {
        BusState::ErrorPassive
    } else if worst >= 96 {
        BusState::ErrorWarning
    } else {
        BusState::Ok
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(class_bits: u32, data: [u8; 8]) -> Option<ErrorEvent> {
        decode_error_frame(CAN_ERR_FLAG | class_bits, &data)
    }

    #[test]
    fn data_frames_are_not_error_frames() {
        assert_eq!(decode_error_frame(50, &[0; 8]), None);
        assert_eq!(decode_error_frame(CAN_EFF_FLAG | 0x1234, &[0; 8]), None);
    }

    #[test]
    fn bus_off_is_reported_as_bus_off_and_a_problem() {
        let e = err(class::BUSOFF, [0; 8]).unwrap();
        assert_eq!(e.state, Some(BusState::BusOff));
        assert!(e.problem);
        // A driver that reports the passive state in the same frame: bus-off wins.
        let e = err(
            class::BUSOFF | class::CRTL,
            [0, crtl::TX_PASSIVE, 0, 0, 0, 0, 0, 0],
        )
        .unwrap();
        assert_eq!(e.state, Some(BusState::BusOff));
    }

    #[test]
    fn controller_states_map_passive_over_warning() {
        let warn = err(class::CRTL, [0, crtl::TX_WARNING, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(warn.state, Some(BusState::ErrorWarning));
        assert!(warn.problem);
        let rx_warn = err(class::CRTL, [0, crtl::RX_WARNING, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(rx_warn.state, Some(BusState::ErrorWarning));
        let passive = err(
            class::CRTL,
            [0, crtl::RX_PASSIVE | crtl::TX_WARNING, 0, 0, 0, 0, 0, 0],
        )
        .unwrap();
        assert_eq!(passive.state, Some(BusState::ErrorPassive));
    }

    #[test]
    fn recovery_notices_return_to_ok_and_are_no_problem() {
        let active = err(class::CRTL, [0, crtl::ACTIVE, 0, 0, 0, 0, 0, 0]).unwrap();
        assert_eq!(active.state, Some(BusState::Ok));
        assert!(!active.problem);
        let restarted = err(class::RESTARTED, [0; 8]).unwrap();
        assert_eq!(restarted.state, Some(BusState::Ok));
        assert!(!restarted.problem);
        let with_counters = err(
            class::CRTL | class::CNT,
            [0, crtl::ACTIVE, 0, 0, 0, 0, 3, 1],
        )
        .unwrap();
        assert!(!with_counters.problem);
        assert_eq!(with_counters.counters, Some((3, 1)));
    }

    #[test]
    fn counters_come_from_bytes_6_and_7_only_with_the_cnt_class() {
        let e = err(class::PROT | class::CNT, [0, 0, 0x08, 0x02, 0, 0, 100, 7]).unwrap();
        assert_eq!(e.counters, Some((100, 7)));
        assert!(e.problem);
        assert_eq!(e.state, None);
        let no_cnt = err(class::PROT, [0, 0, 0x08, 0x02, 0, 0, 100, 7]).unwrap();
        assert_eq!(no_cnt.counters, None);
    }

    #[test]
    fn lost_arbitration_alone_is_no_problem_but_ack_and_bus_errors_are() {
        assert!(
            !err(class::LOSTARB, [3, 0, 0, 0, 0, 0, 0, 0])
                .unwrap()
                .problem
        );
        assert!(err(class::ACK, [0; 8]).unwrap().problem);
        assert!(err(class::BUSERROR, [0; 8]).unwrap().problem);
        assert!(err(class::TX_TIMEOUT, [0; 8]).unwrap().problem);
        assert!(
            err(class::TRX, [0, 0, 0, 0, 0x04, 0, 0, 0])
                .unwrap()
                .problem
        );
    }

    #[test]
    fn a_controller_rx_overflow_is_a_lost_frame() {
        let e = err(class::CRTL, [0, crtl::RX_OVERFLOW, 0, 0, 0, 0, 0, 0]).unwrap();
        assert!(e.rx_overflow);
        assert!(e.problem);
        assert_eq!(e.state, None);
    }

    #[test]
    fn counters_imply_the_iso_thresholds() {
        assert_eq!(state_from_counters(0, 0), BusState::Ok);
        assert_eq!(state_from_counters(95, 0), BusState::Ok);
        assert_eq!(state_from_counters(96, 0), BusState::ErrorWarning);
        assert_eq!(state_from_counters(0, 127), BusState::ErrorWarning);
        assert_eq!(state_from_counters(128, 0), BusState::ErrorPassive);
    }
}
