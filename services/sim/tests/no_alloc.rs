//! The simulator's per-tick body makes no system allocation once warm,
//! while a host drives it open loop and while its watchdog holds.
//!
//! iceoryx2 0.10 allocates a small reference count for every loaned sample
//! (freed on send), so a tick that publishes (telemetry batch, IMU sample)
//! may allocate up to twice per sample; a tick that publishes nothing must
//! not allocate at all.
use tandem_h3::{
    CanBus, CommMode, ControlType, TriggerOut, encode_communication_mode, encode_control_type,
    encode_duty,
};
use tandem_ipc::Ipc;
use tandem_ipc::bus::ShmBus;
use tandem_rt::clock::{Wake, monotonic_ns};
use tandem_rt::pool::{PoolAllocator, count_system_allocations as count_allocations};
use tandem_sim_service::{SimOptions, Simulator, TICK_NS};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

#[test]
fn the_tick_body_allocates_nothing_of_its_own_after_warm_up() {
    let prefix = format!("tdm_sim_alloc_{}_", std::process::id());
    // SAFETY: the only test of this binary; set before any thread reads it.
    unsafe { std::env::set_var(tandem_ipc::PREFIX_ENV, &prefix) };
    {
        let ipc = Ipc::new("sim-alloc").unwrap();
        let config = tandem_config::Config::embedded();
        let start = monotonic_ns();
        let mut sim = Simulator::new(&config, &SimOptions::default(), &ipc, start).unwrap();
        let mut host = ShmBus::host(&ipc).unwrap();
        let (mut silent, mut silent_allocs, mut over) = (0u64, 0u64, 0u64);
        let mut timed_out_ticks = 0u64;
        // Virtual wake-ups: the body does not read the clock for its time.
        for k in 0..3000u64 {
            let t = start + k * TICK_NS;
            // The host: nothing for 0.5 s (the sim publishes only IMU samples),
            // then mode 3 and open loop, duty until 1.5 s, then silence.
            if k == 500 {
                host.send(&encode_communication_mode(
                    CommMode::HighResolution,
                    TriggerOut::Low,
                ))
                .unwrap();
                host.send(&encode_control_type([ControlType::OpenLoop; 6]))
                    .unwrap();
            }
            if (500..1500).contains(&k) {
                for leg in tandem_contract::Leg::ALL {
                    host.send(&encode_duty(leg, [1.0, -1.0, 0.5])).unwrap();
                }
            }
            host.flush(t);
            while host.recv().is_some() {}
            let wake = Wake {
                tick: k,
                scheduled_ns: t,
                woke_ns: t + 1_000,
                missed: 0,
                awaited_ns: t,
            };
            let before = sim.counters.samples_published;
            let (_, n) = count_allocations(|| sim.tick(&wake));
            let published = sim.counters.samples_published - before;
            if sim.state() == tandem_contract::codes::ServiceState::Degraded {
                timed_out_ticks += 1;
            }
            // Warm-up: the first ticks, and the first ticks of streaming
            // (the telemetry publisher connects on its first send).
            if k < 300 || (500..600).contains(&k) {
                continue;
            }
            if published == 0 {
                silent += 1;
                silent_allocs += n;
            } else {
                over += n;
            }
        }
        assert!(
            timed_out_ticks > 0,
            "the MC's watchdog held after the duty stopped"
        );
        assert!(sim.counters.imu_samples > 0);
        assert!(silent > 0, "some ticks published nothing");
        assert_eq!(
            silent_allocs, 0,
            "allocations in ticks that published nothing"
        );
        assert_eq!(
            over, 0,
            "system allocations in ticks that published (iceoryx2's per-sample block is pooled)"
        );
    }
    tandem_ipc::remove_shm_files(&prefix);
}
