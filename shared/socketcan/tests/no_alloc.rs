//! The multi-bus's per-tick work (poll, drain, route, health) makes no
//! system allocation once warm, flood or not.
use tandem_h3::{CanBus, CanFrame, memory_bus_pair};
use tandem_rt::pool::{PoolAllocator, count_system_allocations};
use tandem_socketcan::MultiBus;

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

#[test]
fn a_tick_over_two_buses_allocates_nothing() {
    let (h0, mut d0) = memory_bus_pair(4096);
    let (h1, mut d1) = memory_bus_pair(4096);
    let mut m = MultiBus::new(256);
    m.add("can0", h0, &[50, 52, 59, 71, 83, 85]).unwrap();
    m.add("can1", h1, &[51, 53, 84]).unwrap();
    let mut total = 0;
    for k in 0..2000u64 {
        // A flood on can0 every 100th tick, telemetry otherwise.
        let n = if k % 100 == 50 { 3000 } else { 3 };
        for i in 0..n {
            let _ = d0.send(&CanFrame::new(50 + 2 * (i % 2) as u16, &[1; 6]).unwrap());
        }
        let _ = d1.send(&CanFrame::new(51, &[2; 6]).unwrap());
        let (_, allocs) = count_system_allocations(|| {
            m.poll(k * 1_000_000);
            let mut got = 0u32;
            while m.recv_timed().is_some() {
                got += 1;
            }
            for id in [85u16, 71, 83, 84, 999] {
                let _ = m.send(&CanFrame::new(id, &[0; 6]).unwrap());
            }
            let h = m.health();
            let w = m.wire_counters();
            let f = m.failing().is_some();
            (got, h, w, f)
        });
        while d0.recv().is_some() {}
        while d1.recv().is_some() {}
        if k >= 10 {
            total += allocs;
        }
    }
    assert_eq!(total, 0, "system allocations in warm ticks");
    assert!(
        m.wire_counters().rx_budget_exhausted > 0,
        "the floods hit the budget"
    );
    assert_eq!(m.wire_counters().unrouted, 2000, "ID 999 is on no bus");
}
