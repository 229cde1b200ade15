//! can-io's per-tick body, and its apply of a command between ticks, make
//! no system allocation once warm, in every phase it runs in: starting (no
//! command yet), active (duty frames), safe (e-stop).
//!
//! iceoryx2 0.10 allocates a small reference count for every loaned sample
//! (`SampleMutUninit::new`, `ChunkMutSharedState`), freed when the sample is
//! sent; a publish therefore costs one allocation, occasionally two on a
//! topic with history. The test allows exactly that: no allocation in a
//! tick that published nothing, at most two per published sample otherwise.
use tandem_can_io::{CanIoLoop, Ports, TICK_NS, canio_params, open_bus};
use tandem_canio::{CanIo, Phase};
use tandem_config::BusBackend;
use tandem_contract::codes::CommandKind;
use tandem_contract::sample::tests_support::{zero_command, zero_status};
use tandem_contract::sample::{DriveCommand, OperatorCommand, Stage, Status};
use tandem_contract::topic;
use tandem_h3::CanBus;
use tandem_ipc::Ipc;
use tandem_ipc::bus::ShmBus;
use tandem_rt::clock::{Schedule, monotonic_ns};
use tandem_rt::latency::LatencyHistogram;
use tandem_rt::pool::{PoolAllocator, count_system_allocations as count_allocations};
use tandem_sim::mc::{MainController, McParams, PlantReadout, TELEMETRY_FRAMES};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

fn operator(kind: CommandKind, seq: u64) -> OperatorCommand {
    OperatorCommand {
        seq,
        kind: kind.code(),
        ..zero_command()
    }
}

#[test]
fn the_tick_body_allocates_nothing_after_warm_up() {
    let prefix = format!("tdm_canio_alloc_{}_", std::process::id());
    // SAFETY: the only test of this binary; set before any thread reads it.
    unsafe { std::env::set_var(tandem_ipc::PREFIX_ENV, &prefix) };
    {
        let ipc = Ipc::new("can-io-alloc").unwrap();
        let config = tandem_config::Config::embedded();
        let bus = open_bus(BusBackend::Shm, &ipc, &config).unwrap();
        let ports = Ports::open(&ipc).unwrap();
        let start = monotonic_ns();
        let mut lp = CanIoLoop::new(CanIo::new(canio_params(&config)), bus, ports, start);
        // Armed as the operator's first `resume` does (every can-io starts latched).
        lp.canio.resume().unwrap();
        // The device and the chain, played by this test between ticks.
        let mut device = ShmBus::device(&ipc).unwrap();
        let mut mc = MainController::new(McParams::default()).unwrap();
        let states = ipc
            .subscriber::<tandem_contract::sample::JointState>(&topic::JOINT_STATE)
            .unwrap();
        let wecc = ipc
            .publisher::<DriveCommand>(&topic::DRIVE_COMMAND)
            .unwrap();
        let mut chain = LatencyHistogram::new();
        let mut status = Status {
            service: 1,
            ..zero_status()
        };
        let readout = PlantReadout {
            battery_v: 40.0,
            ..PlantReadout::default()
        };
        let mut schedule = Schedule::new(start, TICK_NS);
        let mut silent_ticks = [0u64; 3];
        let mut allocations = [0u64; 3];
        let mut over_allowance = 0u64;
        let mut phases_seen = [false; 3];
        let mut between_allocations = 0u64;
        for k in 0..1500u64 {
            let wake = schedule.wait();
            // Device side (not counted): take the PC's frames, stream telemetry.
            let now_s = (wake.scheduled_ns - start) as f64 * 1e-9;
            while let Some(f) = device.recv() {
                mc.on_frame(&f, now_s);
            }
            let mut frames = [tandem_h3::CanFrame::default(); TELEMETRY_FRAMES];
            let n = mc.telemetry(now_s, &readout, &mut frames);
            for f in &frames[..n] {
                device.send(f).unwrap();
            }
            device.flush(wake.woke_ns);
            // The chain from 0.3 s on: one command per state, same header.
            if k >= 300
                && let Some(s) = states.latest()
            {
                let mut header = s.header;
                header.stamp(Stage::Wecc, monotonic_ns());
                wecc.publish(DriveCommand::open_loop(header, [2.0; 6]))
                    .unwrap();
                // Taken and applied at once, between the ticks.
                let (_, n) = count_allocations(|| lp.between(monotonic_ns(), &mut chain));
                if k >= 400 {
                    between_allocations += n;
                }
            }
            let estop = (k == 1000).then(|| operator(CommandKind::EStop, 1));
            let phase = lp.canio.phase();
            let published_before = lp.counters.samples_published;
            let (_, n) = count_allocations(|| {
                if let Some(c) = &estop {
                    lp.on_operator(c);
                }
                lp.tick(&wake, &mut chain);
                lp.fill_status(&mut status);
                let _ = lp.state();
            });
            let published = lp.counters.samples_published - published_before;
            // The first ticks of each phase may warm caches of the ports.
            let i = phase as usize;
            if phases_seen[i] {
                if published == 0 {
                    silent_ticks[i] += 1;
                    allocations[i] += n;
                } else {
                    over_allowance += n;
                }
            }
            if k % 100 == 99 {
                phases_seen[i] = true;
            }
        }
        assert_eq!(lp.canio.phase(), Phase::Safe, "e-stop reached the step");
        assert!(
            phases_seen.iter().all(|&s| s),
            "all three phases ran: {phases_seen:?}"
        );
        assert!(chain.percentiles().count > 0, "commands reached can-io");
        assert!(
            lp.counters.applied_between > 0,
            "commands were applied between ticks: {:?}",
            lp.counters
        );
        assert_eq!(
            between_allocations, 0,
            "system allocations applying commands between ticks"
        );
        assert!(lp.bus.health().tx_dropped == 0);
        assert!(
            silent_ticks[Phase::Starting as usize] > 0 && silent_ticks[Phase::Safe as usize] > 0,
            "ticks without a publish ran while holding: {silent_ticks:?}"
        );
        assert_eq!(
            allocations,
            [0, 0, 0],
            "allocations in ticks that published nothing, per phase (starting, active, safe)"
        );
        assert_eq!(
            over_allowance, 0,
            "system allocations in ticks that published (iceoryx2's per-sample block is pooled)"
        );
    }
    tandem_ipc::remove_shm_files(&prefix);
}
