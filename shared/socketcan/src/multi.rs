//! Several buses behind one [`CanBus`], with the ID → bus map of the
//! config's `[[can.bus]]` lists.
use tandem_h3::{BusError, BusHealth, BusState, CanBus, CanFrame, WireCounters};

/// No bus carries this ID.
const NO_BUS: u8 = u8::MAX;
/// Standard IDs are 11 bits.
const N_IDS: usize = 0x800;

/// Most buses one [`MultiBus`] holds (the route table stores a byte).
pub const MAX_BUSES: usize = 8;

struct Named<B> {
    name: String,
    bus: B,
    /// Frames this bus may still deliver in this tick.
    budget: usize,
    budget_hit: bool,
}

/// N buses as one: `send` routes each frame by its ID (an ID no bus
/// carries is refused and counted in [`WireCounters::unrouted`]), `recv`
/// drains the buses in turn, one frame from each, at most
/// `max_rx_per_tick` frames per bus per tick (renewed by [`CanBus::poll`];
/// a bus that uses its whole budget is counted in
/// [`WireCounters::rx_budget_exhausted`] and keeps the rest for the next
/// tick). `health` is the worst bus's state with the counters summed
/// (error counters: the largest); [`MultiBus::failing`] names that bus.
/// Allocation-free after construction.
pub struct MultiBus<B: CanBus> {
    buses: Vec<Named<B>>,
    route: Box<[u8; N_IDS]>,
    cursor: usize,
    max_rx_per_tick: usize,
    unrouted: u64,
    budget_exhausted: u64,
}

impl<B: CanBus> MultiBus<B> {
    /// No buses yet; each bus may deliver `max_rx_per_tick` frames per tick.
    pub fn new(max_rx_per_tick: usize) -> MultiBus<B> {
        MultiBus {
            buses: Vec::with_capacity(MAX_BUSES),
            route: Box::new([NO_BUS; N_IDS]),
            cursor: 0,
            max_rx_per_tick: max_rx_per_tick.max(1),
            unrouted: 0,
            budget_exhausted: 0,
        }
    }

    /// Adds bus `name`, which carries the frames of `ids` (both directions).
    pub fn add(&mut self, name: &str, bus: B, ids: &[u16]) -> Result<(), String> {
        if self.buses.len() >= MAX_BUSES {
            return Err(format!(
                "CAN bus {name}: at most {MAX_BUSES} buses; list fewer [[can.bus]] entries"
            ));
        }
        let index = self.buses.len() as u8;
        for &id in ids {
            let Some(slot) = self.route.get_mut(usize::from(id)) else {
                return Err(format!(
                    "CAN bus {name}: ID {id} is not a standard 11-bit ID; use IDs 0..2047"
                ));
            };
            if *slot != NO_BUS {
                return Err(format!(
                    "CAN bus {name}: ID {id} is already carried by {}; list each ID on one bus",
                    self.buses[usize::from(*slot)].name
                ));
            }
            *slot = index;
        }
        self.buses.push(Named {
            name: name.into(),
            bus,
            budget: self.max_rx_per_tick,
            budget_hit: false,
        });
        Ok(())
    }

    /// The bus that carries `id`.
    pub fn bus_of(&self, id: u16) -> Option<&str> {
        let i = *self.route.get(usize::from(id))?;
        self.buses.get(usize::from(i)).map(|b| b.name.as_str())
    }

    /// The buses, by name, with their health.
    pub fn buses(&self) -> impl Iterator<Item = (&str, BusHealth)> {
        self.buses.iter().map(|b| (b.name.as_str(), b.bus.health()))
    }

    /// The bus `name`, to inspect or (in tests) to drive.
    pub fn bus_mut(&mut self, name: &str) -> Option<&mut B> {
        self.buses
            .iter_mut()
            .find(|b| b.name == name)
            .map(|b| &mut b.bus)
    }

    /// The worst bus when it is not error-active: its name and state.
    pub fn failing(&self) -> Option<(&str, BusState)> {
        self.buses
            .iter()
            .map(|b| (b.name.as_str(), b.bus.health().state))
            .filter(|(_, s)| *s != BusState::Ok)
            .max_by_key(|(_, s)| s.severity())
    }
}

impl<B: CanBus> CanBus for MultiBus<B> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let i = self
            .route
            .get(usize::from(frame.id))
            .copied()
            .unwrap_or(NO_BUS);
        match self.buses.get_mut(usize::from(i)) {
            Some(b) => b.bus.send(frame),
            None => {
                self.unrouted += 1;
                Err(BusError::Io(libc::EDESTADDRREQ))
            }
        }
    }

    fn recv(&mut self) -> Option<CanFrame> {
        self.recv_timed().map(|(f, _)| f)
    }

    fn recv_timed(&mut self) -> Option<(CanFrame, Option<u64>)> {
        let n = self.buses.len();
        for _ in 0..n {
            let i = self.cursor;
            self.cursor = (self.cursor + 1) % n;
            let b = &mut self.buses[i];
            if b.budget == 0 {
                if !b.budget_hit {
                    b.budget_hit = true;
                    self.budget_exhausted += 1;
                }
                continue;
            }
            if let Some(x) = b.bus.recv_timed() {
                b.budget -= 1;
                return Some(x);
            }
        }
        None
    }

    fn poll(&mut self, now_ns: u64) {
        for b in &mut self.buses {
            b.budget = self.max_rx_per_tick;
            b.budget_hit = false;
            b.bus.poll(now_ns);
        }
    }

    fn health(&self) -> BusHealth {
        let mut h = BusHealth {
            state: BusState::Ok,
            tx_error_count: 0,
            rx_error_count: 0,
            tx_dropped: 0,
            rx_overruns: 0,
        };
        for b in &self.buses {
            let x = b.bus.health();
            if x.state.severity() > h.state.severity() {
                h.state = x.state;
            }
            h.tx_error_count = h.tx_error_count.max(x.tx_error_count);
            h.rx_error_count = h.rx_error_count.max(x.rx_error_count);
            h.tx_dropped += x.tx_dropped;
            h.rx_overruns += x.rx_overruns;
        }
        h
    }

    fn wire_counters(&self) -> WireCounters {
        let mut w = WireCounters {
            unrouted: self.unrouted,
            rx_budget_exhausted: self.budget_exhausted,
            ..WireCounters::default()
        };
        for b in &self.buses {
            let x = b.bus.wire_counters();
            w.error_frames += x.error_frames;
            w.malformed += x.malformed;
            w.unrouted += x.unrouted;
            w.rx_budget_exhausted += x.rx_budget_exhausted;
        }
        w
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_h3::{MemoryBus, memory_bus_pair};

    /// A two-bus host with the far ends to play the device.
    fn two_buses(max_rx: usize, capacity: usize) -> (MultiBus<MemoryBus>, MemoryBus, MemoryBus) {
        let (h0, d0) = memory_bus_pair(capacity);
        let (h1, d1) = memory_bus_pair(capacity);
        let mut m = MultiBus::new(max_rx);
        m.add("can0", h0, &[50, 52, 59, 71, 83, 85]).unwrap();
        m.add("can1", h1, &[51, 53, 84]).unwrap();
        (m, d0, d1)
    }

    fn frame(id: u16) -> CanFrame {
        CanFrame::new(id, &[id as u8]).unwrap()
    }

    #[test]
    fn send_routes_each_id_to_its_bus_and_refuses_unknown_ids() {
        let (mut m, mut d0, mut d1) = two_buses(256, 16);
        m.send(&frame(83)).unwrap();
        m.send(&frame(84)).unwrap();
        m.send(&frame(71)).unwrap();
        assert_eq!(d0.recv().map(|f| f.id), Some(83));
        assert_eq!(d0.recv().map(|f| f.id), Some(71));
        assert_eq!(d0.recv(), None);
        assert_eq!(d1.recv().map(|f| f.id), Some(84));
        assert_eq!(d1.recv(), None);
        assert!(m.send(&frame(99)).is_err());
        assert!(
            m.send(&CanFrame {
                id: 0xFFFF,
                dlc: 0,
                data: [0; 8]
            })
            .is_err()
        );
        assert_eq!(m.wire_counters().unrouted, 2);
        assert_eq!(m.bus_of(84), Some("can1"));
        assert_eq!(m.bus_of(99), None);
    }

    #[test]
    fn an_id_on_two_buses_is_refused_with_both_names() {
        let (a, _) = memory_bus_pair(1);
        let (b, _) = memory_bus_pair(1);
        let mut m = MultiBus::new(8);
        m.add("can0", a, &[50, 51]).unwrap();
        let e = m.add("can1", b, &[51]).unwrap_err();
        assert!(
            e.contains("51") && e.contains("can0") && e.contains("can1"),
            "{e}"
        );
    }

    #[test]
    fn recv_takes_the_buses_in_turn() {
        let (mut m, mut d0, mut d1) = two_buses(256, 16);
        for id in [50, 52, 59] {
            d0.send(&frame(id)).unwrap();
        }
        for id in [51, 53] {
            d1.send(&frame(id)).unwrap();
        }
        m.poll(0);
        let got: Vec<u16> = std::iter::from_fn(|| m.recv()).map(|f| f.id).collect();
        assert_eq!(got, vec![50, 51, 52, 53, 59]);
    }

    #[test]
    fn a_flood_is_drained_a_budget_per_tick_and_never_stalls_the_loop() {
        let (mut m, mut d0, mut d1) = two_buses(256, 20_000);
        for _ in 0..10_000 {
            d0.send(&frame(50)).unwrap();
        }
        d1.send(&frame(51)).unwrap();
        m.poll(0);
        let mut n0 = 0;
        let mut n1 = 0;
        while let Some(f) = m.recv() {
            match f.id {
                50 => n0 += 1,
                51 => n1 += 1,
                _ => unreachable!(),
            }
        }
        assert_eq!(n0, 256, "the flooded bus delivers its budget only");
        assert_eq!(n1, 1, "the other bus is still read");
        assert_eq!(m.wire_counters().rx_budget_exhausted, 1);
        // The next tick takes the next budget: nothing is lost.
        m.poll(1_000_000);
        assert_eq!(std::iter::from_fn(|| m.recv()).count(), 256);
        assert_eq!(m.wire_counters().rx_budget_exhausted, 2);
    }

    #[test]
    fn health_is_the_worst_bus_and_names_it() {
        let (m, d0, d1) = two_buses(256, 16);
        assert!(m.health().is_ok());
        assert_eq!(m.failing(), None);
        d1.set_state(BusState::ErrorWarning);
        d0.set_state(BusState::Ok);
        assert_eq!(m.health().state, BusState::ErrorWarning);
        assert_eq!(m.failing(), Some(("can1", BusState::ErrorWarning)));
        d0.set_state(BusState::BusOff);
        assert_eq!(m.health().state, BusState::BusOff);
        assert_eq!(m.failing(), Some(("can0", BusState::BusOff)));
        d1.set_state(BusState::Down);
        assert_eq!(m.failing(), Some(("can1", BusState::Down)));
        d0.set_state(BusState::Ok);
        d1.set_state(BusState::Ok);
        assert_eq!(m.failing(), None);
    }

    #[test]
    fn a_full_queue_on_one_bus_is_counted_in_the_sum() {
        let (mut m, _d0, _d1) = two_buses(256, 1);
        m.send(&frame(83)).unwrap();
        assert_eq!(m.send(&frame(83)), Err(BusError::TxQueueFull));
        m.send(&frame(84)).unwrap();
        assert_eq!(m.send(&frame(84)), Err(BusError::TxQueueFull));
        assert_eq!(m.health().tx_dropped, 2);
    }
}
