//! The simulated CAN bus between can-io and the simulator, over shared memory.
//!
//! [`ShmBus`] implements [`tandem_h3::CanBus`], so can-io's loop drives the
//! simulator exactly as it drives SocketCAN. One direction is one topic of
//! [`CanBatch`] samples: the frames a side sends within one 1 kHz tick are
//! collected in a fixed array and published as one batch by
//! [`ShmBus::flush`], called once per tick (one loan, one notify per tick
//! instead of one per frame).
//!
//! - A batch holds at most [`CAN_BATCH_FRAMES`] frames; a send beyond that
//!   is refused with [`BusError::TxQueueFull`] and counted in
//!   [`BusHealth::tx_dropped`], as a full SocketCAN queue would be.
//! - Nobody on the other side (the simulator not running) is not an error:
//!   the batch simply reaches nobody, as frames on an unpowered bus do;
//!   can-io's telemetry watchdog notices.
//! - The batch header's `cycle` carries the sender's batch sequence number
//!   (not a 100 Hz cycle), so the receiver counts batches lost to a full
//!   queue in [`BusHealth::rx_overruns`]. A sequence that starts again (the
//!   peer restarted) is not counted as a loss.
//! - Batches whose frame count exceeds [`CAN_BATCH_FRAMES`] (a foreign or
//!   corrupted writer) are dropped and counted in [`ShmBus::malformed_batches`].
//!
//! Nothing allocates after construction: the send buffer and the batch
//! being drained are fixed-size fields.
use tandem_contract::sample::{CAN_BATCH_FRAMES, CanBatch, Header, WireCanFrame};
use tandem_contract::topic;
use tandem_h3::{BusError, BusHealth, BusState, CanBus, CanFrame};

use crate::{Ipc, IpcError, Pub, Sub};

/// Which end of the simulated bus a [`ShmBus`] is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Side {
    /// The PC (can-io): sends on `can_to_device`, receives on `can_to_host`.
    Host,
    /// The simulated main controller: sends on `can_to_host`, receives on `can_to_device`.
    Device,
}

/// One end of the simulated CAN bus.
pub struct ShmBus {
    side: Side,
    tx: Pub<CanBatch>,
    rx: Sub<CanBatch>,
    /// Frames sent since the last flush.
    out: CanBatch,
    /// The batch being drained by `recv` and the next frame's index in it.
    inbox: CanBatch,
    inbox_pos: usize,
    tx_seq: u64,
    /// Sequence number of the last batch received, if any.
    rx_seq: Option<u64>,
    tx_dropped: u64,
    rx_overruns: u64,
    malformed: u64,
    publish_failures: u64,
}

const EMPTY_BATCH: CanBatch = CanBatch {
    header: Header::new(0, 0),
    stamp_ns: 0,
    n: 0,
    bus: 0,
    frames: [WireCanFrame {
        id: 0,
        dlc: 0,
        reserved: 0,
        data: [0; 8],
    }; CAN_BATCH_FRAMES],
};

impl ShmBus {
    /// can-io's end: sends to the device, receives from it.
    pub fn host(ipc: &Ipc) -> Result<ShmBus, IpcError> {
        ShmBus::open(ipc, Side::Host)
    }

    /// The simulator's end: receives the PC's frames, sends telemetry.
    pub fn device(ipc: &Ipc) -> Result<ShmBus, IpcError> {
        ShmBus::open(ipc, Side::Device)
    }

    fn open(ipc: &Ipc, side: Side) -> Result<ShmBus, IpcError> {
        let (tx, rx) = match side {
            Side::Host => (topic::SIM_CAN_TO_DEVICE, topic::SIM_CAN_TO_HOST),
            Side::Device => (topic::SIM_CAN_TO_HOST, topic::SIM_CAN_TO_DEVICE),
        };
        Ok(ShmBus {
            side,
            tx: ipc.publisher::<CanBatch>(&tx)?,
            rx: ipc.subscriber::<CanBatch>(&rx)?,
            out: EMPTY_BATCH,
            inbox: EMPTY_BATCH,
            inbox_pos: 0,
            tx_seq: 0,
            rx_seq: None,
            tx_dropped: 0,
            rx_overruns: 0,
            malformed: 0,
            publish_failures: 0,
        })
    }

    pub fn side(&self) -> Side {
        self.side
    }

    /// Frames waiting for the next [`ShmBus::flush`].
    pub fn pending_tx(&self) -> usize {
        self.out.n as usize
    }

    /// Publishes the frames sent since the last flush as one batch stamped
    /// `now_ns` (CLOCK_MONOTONIC) and wakes the other side; returns how many
    /// frames went out. Nothing is published when nothing was sent. A
    /// failed publish (shared memory exhausted) loses the batch; its frames
    /// are counted in [`BusHealth::tx_dropped`] and
    /// [`ShmBus::publish_failures`].
    pub fn flush(&mut self, now_ns: u64) -> usize {
        let n = self.out.n as usize;
        if n == 0 {
            return 0;
        }
        self.out.header = Header::new(self.tx_seq, now_ns);
        self.out.stamp_ns = now_ns;
        self.tx_seq += 1;
        let sent = match self.tx.publish(self.out) {
            Ok(()) => n,
            Err(_) => {
                self.publish_failures += 1;
                self.tx_dropped += n as u64;
                0
            }
        };
        self.out.n = 0;
        sent
    }

    /// Batches dropped on receipt because their frame count was impossible.
    pub fn malformed_batches(&self) -> u64 {
        self.malformed
    }

    /// Flushes that could not publish.
    pub fn publish_failures(&self) -> u64 {
        self.publish_failures
    }

    /// Takes the next batch off the topic into `inbox`; false when none is queued.
    fn next_batch(&mut self) -> bool {
        while let Some(b) = self.rx.next() {
            if b.n as usize > CAN_BATCH_FRAMES {
                self.malformed += 1;
                continue;
            }
            let seq = b.header.cycle;
            if let Some(last) = self.rx_seq
                && seq > last + 1
            {
                self.rx_overruns += seq - last - 1;
            }
            self.rx_seq = Some(seq);
            self.inbox = b;
            self.inbox_pos = 0;
            return true;
        }
        false
    }
}

impl CanBus for ShmBus {
    /// Adds `frame` to this tick's batch; refused when the batch is full.
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let n = self.out.n as usize;
        if n >= CAN_BATCH_FRAMES {
            self.tx_dropped += 1;
            return Err(BusError::TxQueueFull);
        }
        self.out.frames[n] = WireCanFrame {
            id: frame.id,
            dlc: frame.dlc,
            reserved: 0,
            data: frame.data,
        };
        self.out.n += 1;
        Ok(())
    }

    /// The next received frame, batch by batch in arrival order; never waits.
    fn recv(&mut self) -> Option<CanFrame> {
        while self.inbox_pos >= self.inbox.n as usize {
            if !self.next_batch() {
                return None;
            }
        }
        let w = self.inbox.frames[self.inbox_pos];
        self.inbox_pos += 1;
        Some(CanFrame {
            id: w.id,
            dlc: w.dlc,
            data: w.data,
        })
    }

    /// Always error-active (shared memory has no error counters); losses
    /// show in `tx_dropped` and `rx_overruns`.
    fn health(&self) -> BusHealth {
        BusHealth {
            state: BusState::Ok,
            tx_error_count: 0,
            rx_error_count: 0,
            tx_dropped: self.tx_dropped,
            rx_overruns: self.rx_overruns,
        }
    }
}

impl core::fmt::Debug for ShmBus {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("ShmBus")
            .field("side", &self.side)
            .field("pending_tx", &self.out.n)
            .field("health", &self.health())
            .field("malformed", &self.malformed)
            .finish()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use core::time::Duration;
    use iceoryx2::prelude::*;

    struct TestPrefix(String, Config);

    impl Drop for TestPrefix {
        fn drop(&mut self) {
            crate::remove_shm_files(&self.0);
        }
    }

    fn test_config(tag: &str) -> TestPrefix {
        let mut c = Config::default();
        let prefix = format!("tdmb_{}_{tag}_", std::process::id());
        c.global.prefix = FileName::new(prefix.as_bytes()).unwrap();
        TestPrefix(prefix, c)
    }

    fn frame(id: u16, byte: u8) -> CanFrame {
        CanFrame::new(id, &[byte, byte.wrapping_add(1), 3]).unwrap()
    }

    #[test]
    fn frames_of_one_tick_arrive_at_the_other_side_in_order_after_flush() {
        let p = test_config("order");
        let host_node = Ipc::with_config("bus-host", &p.1).unwrap();
        let dev_node = Ipc::with_config("bus-dev", &p.1).unwrap();
        let mut host = ShmBus::host(&host_node).unwrap();
        let mut dev = ShmBus::device(&dev_node).unwrap();

        for i in 0..5u8 {
            host.send(&frame(70 + u16::from(i), i)).unwrap();
        }
        assert!(dev.recv().is_none(), "nothing is published before flush");
        assert_eq!(host.flush(1_000), 5);
        assert_eq!(host.pending_tx(), 0);
        for i in 0..5u8 {
            let f = dev.recv().expect("frame of the batch");
            assert_eq!(f, frame(70 + u16::from(i), i));
        }
        assert!(dev.recv().is_none());

        // And the other direction, two ticks queued before the reader drains.
        dev.send(&frame(50, 9)).unwrap();
        dev.flush(2_000);
        dev.send(&frame(51, 8)).unwrap();
        dev.send(&frame(59, 7)).unwrap();
        dev.flush(3_000);
        let ids: Vec<u16> = core::iter::from_fn(|| host.recv()).map(|f| f.id).collect();
        assert_eq!(ids, [50, 51, 59]);
        assert_eq!(host.health().rx_overruns, 0);
        assert!(host.health().is_ok());
    }

    #[test]
    fn a_full_batch_refuses_and_counts_the_frame() {
        let p = test_config("full");
        let node = Ipc::with_config("bus-full", &p.1).unwrap();
        let mut host = ShmBus::host(&node).unwrap();
        let mut dev = ShmBus::device(&node).unwrap();
        for i in 0..CAN_BATCH_FRAMES {
            host.send(&frame(83, i as u8)).unwrap();
        }
        assert_eq!(host.send(&frame(84, 0)), Err(BusError::TxQueueFull));
        assert_eq!(host.send(&frame(84, 1)), Err(BusError::TxQueueFull));
        assert_eq!(host.health().tx_dropped, 2);
        assert_eq!(host.flush(5), CAN_BATCH_FRAMES);
        let got: Vec<CanFrame> = core::iter::from_fn(|| dev.recv()).collect();
        assert_eq!(got.len(), CAN_BATCH_FRAMES);
        assert!(
            got.iter().all(|f| f.id == 83),
            "the refused frames never travel"
        );
        // The next tick has room again.
        assert!(host.send(&frame(84, 2)).is_ok());
    }

    #[test]
    fn nobody_listening_is_not_an_error() {
        let p = test_config("alone");
        let node = Ipc::with_config("bus-alone", &p.1).unwrap();
        let mut host = ShmBus::host(&node).unwrap();
        for tick in 0..200u64 {
            host.send(&frame(71, 0)).unwrap();
            assert_eq!(host.flush(tick), 1);
        }
        assert_eq!(host.publish_failures(), 0);
        assert_eq!(host.health().tx_dropped, 0);
        assert!(host.recv().is_none());
    }

    #[test]
    fn batches_lost_to_a_full_queue_are_counted_as_overruns() {
        let p = test_config("overrun");
        let node = Ipc::with_config("bus-overrun", &p.1).unwrap();
        let mut host = ShmBus::host(&node).unwrap();
        let mut dev = ShmBus::device(&node).unwrap();
        dev.send(&frame(50, 0)).unwrap();
        dev.flush(0);
        assert!(host.recv().is_some());
        // More batches than the topic's buffer before the reader drains:
        // the oldest are overwritten, and the gap in sequence numbers shows it.
        let batches = topic::SIM_CAN_TO_HOST.buffer as u64 + 10;
        for i in 1..=batches {
            dev.send(&frame(50, i as u8)).unwrap();
            dev.flush(i);
        }
        let received = core::iter::from_fn(|| host.recv()).count() as u64;
        assert!(received < batches);
        assert_eq!(host.health().rx_overruns, batches - received);
    }

    #[test]
    fn flush_wakes_a_waiting_subscriber_of_the_topic() {
        let p = test_config("wake");
        let node = Ipc::with_config("bus-wake", &p.1).unwrap();
        let mut host = ShmBus::host(&node).unwrap();
        let watcher = node
            .subscriber::<CanBatch>(&topic::SIM_CAN_TO_DEVICE)
            .unwrap();
        host.send(&frame(85, 3)).unwrap();
        host.flush(42);
        assert!(watcher.wait(Duration::from_secs(1)));
        let b = watcher.next().unwrap();
        assert_eq!((b.n, b.stamp_ns, b.frames[0].id), (1, 42, 85));
    }
}
