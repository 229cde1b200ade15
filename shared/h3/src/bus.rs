//! The bus abstraction and an in-process bus for lockstep simulation.
//!
//! [`CanBus`] never blocks: `send` either queues the frame or says why not,
//! `recv` returns what is already there. A SocketCAN backend implements the
//! same trait with a non-blocking socket.
use crate::frame::CanFrame;
use core::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU8, AtomicU32, AtomicU64, AtomicUsize, Ordering};

/// A CAN controller's state, as SocketCAN reports it, plus "down".
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum BusState {
    /// Error-active: normal operation.
    Ok = 0,
    /// An error counter passed 96; still transmitting.
    ErrorWarning = 1,
    /// An error counter passed 127; transmits, but no longer signals errors.
    ErrorPassive = 2,
    /// Too many transmit errors: the controller left the bus.
    BusOff = 3,
    /// The interface is administratively down or gone.
    Down = 4,
}

impl BusState {
    const fn from_u8(v: u8) -> BusState {
        match v {
            0 => BusState::Ok,
            1 => BusState::ErrorWarning,
            2 => BusState::ErrorPassive,
            3 => BusState::BusOff,
            _ => BusState::Down,
        }
    }
}

/// A snapshot of the bus's health.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BusHealth {
    pub state: BusState,
    /// The controller's transmit error counter (TEC), 0 when not known.
    pub tx_error_count: u16,
    /// The controller's receive error counter (REC), 0 when not known.
    pub rx_error_count: u16,
    /// Frames refused by `send` because the transmit queue was full.
    pub tx_dropped: u64,
    /// Frames lost because the receive queue overflowed.
    pub rx_overruns: u64,
}

impl BusHealth {
    /// Error-active: nothing to report.
    pub fn is_ok(&self) -> bool {
        self.state == BusState::Ok
    }

    /// Frames can still be sent (not bus-off, not down).
    pub fn can_transmit(&self) -> bool {
        !matches!(self.state, BusState::BusOff | BusState::Down)
    }
}

/// Why a frame was not sent.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BusError {
    /// The transmit queue is full; the frame was dropped and counted.
    TxQueueFull,
    /// The interface is down.
    Down,
    /// The controller is bus-off.
    BusOff,
    /// Another OS error, by errno.
    Io(i32),
}

impl fmt::Display for BusError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            BusError::TxQueueFull => f.write_str(
                "CAN transmit queue full: the bus is saturated or nobody acknowledges; lower the frame rate or check that the exoskeleton is powered and the bus terminated",
            ),
            BusError::Down => f.write_str(
                "CAN interface is down: bring it up, e.g. `ip link set can0 up type can bitrate 1000000`",
            ),
            BusError::BusOff => f.write_str(
                "CAN controller is bus-off after repeated errors: check wiring, termination and the 1 Mbit/s bit rate, then restart the interface",
            ),
            BusError::Io(errno) => write!(
                f,
                "CAN I/O error (OS error {errno}): check that the interface exists, is up and is not used exclusively by another program"
            ),
        }
    }
}

impl std::error::Error for BusError {}

impl BusState {
    /// How bad the state is, for picking the worst of several buses:
    /// Ok 0 < ErrorWarning < ErrorPassive < BusOff < Down 4.
    pub const fn severity(self) -> u8 {
        self as u8
    }

    /// The state's name, as `ip -details link` spells the controller states.
    pub const fn name(self) -> &'static str {
        match self {
            BusState::Ok => "error-active",
            BusState::ErrorWarning => "error-warning",
            BusState::ErrorPassive => "error-passive",
            BusState::BusOff => "bus-off",
            BusState::Down => "down",
        }
    }
}

/// What a bus backend saw on the wire besides data frames, cumulative
/// since it was opened. Kept apart from [`BusHealth`] so that backends
/// without these notions (the in-process buses) need not fill them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WireCounters {
    /// Error frames that signalled a problem (bus errors, controller
    /// warnings, bus-off, missing ACK, transceiver faults); the recovery
    /// notices (restarted, back to error-active) are not counted.
    pub error_frames: u64,
    /// Frames received that are not classic standard data frames (extended
    /// IDs, remote requests, a DLC over 8): ignored.
    pub malformed: u64,
    /// Frames `send` refused because no bus carries their ID.
    pub unrouted: u64,
    /// Ticks on which a bus still had frames when the per-tick receive
    /// budget ran out (a flood): the rest waits for the next tick.
    pub rx_budget_exhausted: u64,
}

/// A CAN bus endpoint. No method may block or wait.
pub trait CanBus {
    /// Queues `frame` for transmission, or says why it could not.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError>;
    /// The oldest received frame, if any; never waits.
    fn recv(&mut self) -> Option<CanFrame>;
    /// The bus's current state and counters.
    fn health(&self) -> BusHealth;

    /// [`CanBus::recv`] with the frame's receive time, CLOCK_MONOTONIC ns,
    /// when the backend knows it (the kernel's timestamp for SocketCAN);
    /// `None` when the caller should use its own clock.
    fn recv_timed(&mut self) -> Option<(CanFrame, Option<u64>)> {
        self.recv().map(|f| (f, None))
    }

    /// Called once per tick before the receive drain, at CLOCK_MONOTONIC
    /// `now_ns`: a backend renews its per-tick receive budget, samples its
    /// clock offsets and retries a lost interface here. Never blocks.
    fn poll(&mut self, now_ns: u64) {
        let _ = now_ns;
    }

    /// Error frames, malformed and unrouted frames, receive-budget overruns.
    fn wire_counters(&self) -> WireCounters {
        WireCounters::default()
    }
}

/// One slot of a ring: the frame packed into two atomics, so the ring is
/// `Send + Sync` without `unsafe` or a lock.
#[derive(Default)]
struct Slot {
    /// id in bits 0..16, dlc in bits 16..24.
    meta: AtomicU32,
    data: AtomicU64,
}

/// A fixed-capacity single-producer single-consumer FIFO. Each direction of
/// a [`memory_bus_pair`] has one; exactly one endpoint pushes, the other pops.
struct Ring {
    slots: Box<[Slot]>,
    /// Frames popped (consumer-owned), wrapping.
    head: AtomicUsize,
    /// Frames pushed (producer-owned), wrapping.
    tail: AtomicUsize,
    dropped: AtomicU64,
}

impl Ring {
    fn new(capacity: usize) -> Ring {
        Ring {
            slots: (0..capacity).map(|_| Slot::default()).collect(),
            head: AtomicUsize::new(0),
            tail: AtomicUsize::new(0),
            dropped: AtomicU64::new(0),
        }
    }

    fn push(&self, f: &CanFrame) -> bool {
        let tail = self.tail.load(Ordering::Relaxed);
        let head = self.head.load(Ordering::Acquire);
        if tail.wrapping_sub(head) >= self.slots.len() {
            self.dropped.fetch_add(1, Ordering::Relaxed);
            return false;
        }
        let slot = &self.slots[tail % self.slots.len()];
        slot.meta.store(
            u32::from(f.id) | (u32::from(f.dlc) << 16),
            Ordering::Relaxed,
        );
        slot.data
            .store(u64::from_le_bytes(f.data), Ordering::Relaxed);
        self.tail.store(tail.wrapping_add(1), Ordering::Release);
        true
    }

    fn pop(&self) -> Option<CanFrame> {
        let head = self.head.load(Ordering::Relaxed);
        let tail = self.tail.load(Ordering::Acquire);
        if head == tail {
            return None;
        }
        let slot = &self.slots[head % self.slots.len()];
        let meta = slot.meta.load(Ordering::Relaxed);
        let data = slot.data.load(Ordering::Relaxed).to_le_bytes();
        self.head.store(head.wrapping_add(1), Ordering::Release);
        Some(CanFrame {
            id: meta as u16,
            dlc: (meta >> 16) as u8,
            data,
        })
    }

    fn len(&self) -> usize {
        self.tail
            .load(Ordering::Acquire)
            .wrapping_sub(self.head.load(Ordering::Acquire))
    }
}

struct Link {
    /// rings[0]: end A → end B; rings[1]: end B → end A.
    rings: [Ring; 2],
    state: AtomicU8,
}

/// One end of an in-process CAN link made by [`memory_bus_pair`].
///
/// What one end sends the other receives, in order. Each direction holds at
/// most `capacity` frames, preallocated: a full queue refuses the frame with
/// [`BusError::TxQueueFull`] and counts it in [`BusHealth::tx_dropped`];
/// nothing allocates after construction. `Send` (lock-free rings), so the
/// ends may live on different threads.
pub struct MemoryBus {
    link: Arc<Link>,
    /// 0 for end A, 1 for end B: index of the ring this end sends on.
    side: usize,
}

/// Two connected endpoints, each direction with room for `capacity` frames
/// (0 makes a bus whose every send is refused as queue-full).
pub fn memory_bus_pair(capacity: usize) -> (MemoryBus, MemoryBus) {
    let link = Arc::new(Link {
        rings: [Ring::new(capacity), Ring::new(capacity)],
        state: AtomicU8::new(BusState::Ok as u8),
    });
    (
        MemoryBus {
            link: Arc::clone(&link),
            side: 0,
        },
        MemoryBus { link, side: 1 },
    )
}

impl MemoryBus {
    fn tx(&self) -> &Ring {
        &self.link.rings[self.side]
    }

    fn rx(&self) -> &Ring {
        &self.link.rings[1 - self.side]
    }

    /// Sets the state of the whole link (both ends), to simulate bus faults.
    /// While `BusOff` or `Down`, `send` fails with that error and `recv`
    /// returns nothing; frames already queued are delivered once it recovers.
    pub fn set_state(&self, state: BusState) {
        self.link.state.store(state as u8, Ordering::Relaxed);
    }

    /// Frames waiting to be received at this end.
    pub fn rx_pending(&self) -> usize {
        self.rx().len()
    }

    fn state(&self) -> BusState {
        BusState::from_u8(self.link.state.load(Ordering::Relaxed))
    }
}

impl CanBus for MemoryBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        match self.state() {
            BusState::Down => return Err(BusError::Down),
            BusState::BusOff => return Err(BusError::BusOff),
            _ => {}
        }
        if self.tx().push(frame) {
            Ok(())
        } else {
            Err(BusError::TxQueueFull)
        }
    }

    fn recv(&mut self) -> Option<CanFrame> {
        if !self.health().can_transmit() {
            return None;
        }
        self.rx().pop()
    }

    fn health(&self) -> BusHealth {
        BusHealth {
            state: self.state(),
            tx_error_count: 0,
            rx_error_count: 0,
            tx_dropped: self.tx().dropped.load(Ordering::Relaxed),
            rx_overruns: 0,
        }
    }
}

impl fmt::Debug for MemoryBus {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("MemoryBus")
            .field("side", &self.side)
            .field("capacity", &self.tx().slots.len())
            .field("rx_pending", &self.rx_pending())
            .field("health", &self.health())
            .finish()
    }
}
