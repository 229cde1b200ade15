//! Where the time of one iceoryx2 hop goes, as tandem's topics use it, and
//! what another event implementation changes (the event path of docs/architecture.md, "Timing").
//!
//! Two parts, each run for iceoryx2's default `ipc::Service` (event: a Unix
//! datagram socket per listener) and for [`SemService`] (the same service
//! with iceoryx2-cal's `SemaphoreShmCountingBitSet` event: a semaphore in
//! shared memory, no file descriptor):
//!
//! 1. Costs on the publishing thread, one process: loan + write + send of a
//!    200-byte sample; `notify()` with no listener; `notify()` with one
//!    listener that is drained every time (what can-io's per-tick
//!    `clear_wakeups` made every drive command cost); and the drain itself.
//! 2. Cross-process wake: a ping-pong between this process and a child,
//!    each publishing + notifying and then blocking on its listener; one
//!    hop = half the round trip. `--cpu N` pins both to one core (the
//!    chain's plan), else they float.
//!
//! Usage: `ipc_event_path [--samples N] [--cpu N]`; prints one line per
//! figure (p50 / p99 / p99.9 / max, µs).
use core::fmt::Debug;
use core::time::Duration;
use std::process::{Command, ExitCode};

use iceoryx2::prelude::*;
use iceoryx2::service::Service;
use iceoryx2_bb_elementary_traits::testing::abandonable::Abandonable;
use iceoryx2_cal::shm_allocator::bump_allocator::BumpAllocator;
use iceoryx2_cal::shm_allocator::pool_allocator::PoolAllocator;
use iceoryx2_cal::*;
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;

/// iceoryx2's `ipc::Service` with the semaphore event: every associated
/// type copied from iceoryx2 0.10's `service/ipc.rs` but `Event`.
#[derive(Debug, Clone)]
pub struct SemService {}

impl Service for SemService {
    type StaticStorage = static_storage::recommended::Ipc;
    type ConfigSerializer = serialize::recommended::Recommended;
    type PersistentDynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::PersistentIpc<T>;
    type Bag = bag::recommended::Recommended;
    type DynamicStorage<T: Debug + Send + Sync + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<T>;
    type ServiceNameHasher = hash::recommended::Recommended;
    type SharedMemory = shared_memory::recommended::Ipc<PoolAllocator>;
    type ResizableSharedMemory = resizable_shared_memory::recommended::Ipc<PoolAllocator>;
    type Connection = zero_copy_connection::recommended::Ipc;
    type Event = event::SemaphoreShmCountingBitSet;
    type Monitoring = monitoring::recommended::Ipc;
    type Reactor = reactor::recommended::Ipc;
    type ArcThreadSafetyPolicy<T: Send + Debug + Abandonable> =
        arc_sync_policy::single_threaded::SingleThreaded<T>;
    type BlackboardMgmt<KeyType: Send + Sync + Debug + ZeroCopySend + 'static> =
        dynamic_storage::recommended::Ipc<KeyType>;
    type BlackboardPayload = shared_memory::recommended::Ipc<BumpAllocator>;
    type UniqueId = iceoryx2::unique_id_generator::unique_system_id::UniqueSystemId;
}

impl iceoryx2::service::internal::ServiceInternal<SemService> for SemService {}

/// A sample the size of tandem's joint state (200 bytes).
#[derive(Debug, Clone, Copy, ZeroCopySend)]
#[repr(C)]
struct Payload {
    seq: u64,
    sent_ns: u64,
    rest: [u64; 23],
}

const STOP: u64 = u64::MAX;

fn fail(what: &str, e: impl Debug) -> String {
    format!("{what} failed ({e:?}); check that /dev/shm is writable")
}

struct Ports<S: Service> {
    publisher: iceoryx2::port::publisher::Publisher<S, Payload, ()>,
    notifier: iceoryx2::port::notifier::Notifier<S>,
    subscriber: iceoryx2::port::subscriber::Subscriber<S, Payload, ()>,
    listener: iceoryx2::port::listener::Listener<S>,
    _node: Node<S>,
}

/// Publisher + notifier on `out`, subscriber + listener on `inp`.
fn ports<S: Service>(prefix: &str, name: &str, out: &str, inp: &str) -> Result<Ports<S>, String> {
    let mut c = Config::default();
    c.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| fail("prefix", e))?;
    let node = NodeBuilder::new()
        .name(&NodeName::new(name).map_err(|e| fail("node name", e))?)
        .config(&c)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<S>()
        .map_err(|e| fail("node", e))?;
    let topic = |n: &str| -> Result<_, String> {
        let sn = ServiceName::new(n).map_err(|e| fail("service name", e))?;
        let ps = node
            .service_builder(&sn)
            .publish_subscribe::<Payload>()
            .history_size(0)
            .subscriber_max_buffer_size(4)
            .open_or_create()
            .map_err(|e| fail("pub/sub service", e))?;
        let ev = node
            .service_builder(&sn)
            .event()
            .open_or_create()
            .map_err(|e| fail("event service", e))?;
        Ok((ps, ev))
    };
    let (ops, oev) = topic(out)?;
    let (ips, iev) = topic(inp)?;
    Ok(Ports {
        publisher: ops
            .publisher_builder()
            .create()
            .map_err(|e| fail("publisher", e))?,
        notifier: oev
            .notifier_builder()
            .create()
            .map_err(|e| fail("notifier", e))?,
        subscriber: ips
            .subscriber_builder()
            .create()
            .map_err(|e| fail("subscriber", e))?,
        listener: iev
            .listener_builder()
            .create()
            .map_err(|e| fail("listener", e))?,
        _node: node,
    })
}

fn send<S: Service>(p: &Ports<S>, seq: u64, sent_ns: u64) -> Result<(), String> {
    let s = p.publisher.loan_uninit().map_err(|e| fail("loan", e))?;
    s.write_payload(Payload {
        seq,
        sent_ns,
        rest: [0; 23],
    })
    .send()
    .map_err(|e| fail("send", e))?;
    Ok(())
}

fn line(what: &str, h: &LatencyHistogram) {
    let p = h.percentiles();
    println!(
        "{what:<58} n {:6}  p50 {:8.2}  p99 {:8.2}  p99.9 {:8.2}  max {:9.2} µs",
        p.count, p.p50_us, p.p99_us, p.p999_us, p.max_us
    );
}

/// Part 1: costs on the publishing thread.
fn costs<S: Service>(label: &str, prefix: &str, n: usize) -> Result<(), String> {
    // "a" has this process's listener; "b" has none.
    let a = ports::<S>(prefix, "costs", "a", "a")?;
    let b = ports::<S>(prefix, "costs_b", "b", "c")?;
    let (mut send_h, mut notify_none, mut notify_one, mut drain) = (
        LatencyHistogram::new(),
        LatencyHistogram::new(),
        LatencyHistogram::new(),
        LatencyHistogram::new(),
    );
    for i in 0..n as u64 {
        let t0 = monotonic_ns();
        send(&b, i, t0)?;
        let t1 = monotonic_ns();
        b.notifier.notify().map_err(|e| fail("notify", e))?;
        let t2 = monotonic_ns();
        a.notifier.notify().map_err(|e| fail("notify", e))?;
        let t3 = monotonic_ns();
        let _ = a.listener.try_wait(|_| {});
        let t4 = monotonic_ns();
        while a.subscriber.receive().ok().flatten().is_some() {}
        send_h.record_ns(t1 - t0);
        notify_none.record_ns(t2 - t1);
        notify_one.record_ns(t3 - t2);
        drain.record_ns(t4 - t3);
    }
    line(&format!("{label}: loan + write + send (200 B)"), &send_h);
    line(&format!("{label}: notify, no listener"), &notify_none);
    line(
        &format!("{label}: notify, one listener drained each time"),
        &notify_one,
    );
    line(
        &format!("{label}: drain of that listener (try_wait)"),
        &drain,
    );
    Ok(())
}

/// The child of part 2: echoes every sample back until STOP.
fn echo<S: Service>(prefix: &str) -> Result<(), String> {
    let p = ports::<S>(prefix, "echo", "pong", "ping")?;
    loop {
        p.listener
            .blocking_wait(|_| {})
            .map_err(|e| fail("wait", e))?;
        while let Some(s) = p.subscriber.receive().map_err(|e| fail("receive", e))? {
            let v = *s;
            if v.seq == STOP {
                return Ok(());
            }
            send(&p, v.seq, v.sent_ns)?;
            p.notifier.notify().map_err(|e| fail("notify", e))?;
        }
    }
}

/// Part 2: one cross-process hop, from a ping-pong.
fn wake<S: Service>(
    label: &str,
    prefix: &str,
    which: &str,
    n: usize,
    cpu: Option<usize>,
) -> Result<(), String> {
    let p = ports::<S>(prefix, "ping", "ping", "pong")?;
    let mut cmd = Command::new(std::env::current_exe().map_err(|e| e.to_string())?);
    cmd.args(["--echo", which, "--prefix", prefix]);
    if let Some(c) = cpu {
        cmd.args(["--cpu", &c.to_string()]);
    }
    let mut child = cmd
        .spawn()
        .map_err(|e| format!("cannot start the echo process: {e}"))?;
    // Until the echo process is connected, pings go unanswered.
    let mut h = LatencyHistogram::new();
    let mut seq = 0u64;
    let mut answered = 0usize;
    while answered < n {
        seq += 1;
        let t0 = monotonic_ns();
        send(&p, seq, t0)?;
        p.notifier.notify().map_err(|e| fail("notify", e))?;
        let mut got = false;
        let until = std::time::Instant::now() + Duration::from_millis(200);
        while !got && std::time::Instant::now() < until {
            // The semaphore event's timed_wait polls: it is used only
            // until the echo is connected; after, both block.
            if answered == 0 {
                let _ = p.listener.timed_wait(|_| {}, Duration::from_millis(5));
            } else {
                let _ = p.listener.blocking_wait(|_| {});
            }
            while let Some(s) = p.subscriber.receive().map_err(|e| fail("receive", e))? {
                if s.seq == seq {
                    got = true;
                }
            }
        }
        if got {
            if answered > 0 {
                h.record_ns((monotonic_ns() - t0) / 2);
            }
            answered += 1;
        }
        // 100 Hz, as the chain runs: every hop wakes an idle process.
        std::thread::sleep(Duration::from_millis(2));
    }
    send(&p, STOP, 0)?;
    p.notifier.notify().map_err(|e| fail("notify", e))?;
    let _ = child.wait();
    line(
        &format!(
            "{label}: one hop, notify → wake → receive ({})",
            if cpu.is_some() {
                "same core"
            } else {
                "floating"
            }
        ),
        &h,
    );
    Ok(())
}

fn pin(cpu: Option<usize>) {
    let plan = tandem_rt::setup::RtPlan {
        priority: 80,
        cpu,
        lock_memory: true,
        prefault_stack_kb: 256,
    };
    let r = tandem_rt::setup::apply(&plan);
    if !r.warnings.is_empty() {
        eprintln!("{}", r.summary("ipc_event_path"));
    }
}

fn run() -> Result<(), String> {
    let mut n = 2000usize;
    let mut cpu = None;
    let mut echo_of = None;
    let mut prefix = None;
    let mut it = std::env::args().skip(1);
    while let Some(a) = it.next() {
        let mut val = || it.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--samples" => n = val()?.parse().map_err(|_| "--samples needs a count")?,
            "--cpu" => cpu = Some(val()?.parse().map_err(|_| "--cpu needs a CPU number")?),
            "--echo" => echo_of = Some(val()?),
            "--prefix" => prefix = Some(val()?),
            other => {
                return Err(format!(
                    "unknown argument `{other}`; usage: ipc_event_path [--samples N] [--cpu N]"
                ));
            }
        }
    }
    pin(cpu);
    if let (Some(which), Some(prefix)) = (echo_of, &prefix) {
        return match which.as_str() {
            "sem" => echo::<SemService>(prefix),
            _ => echo::<ipc::Service>(prefix),
        };
    }
    let base = format!("tdmev_{}_", std::process::id());
    let clean = |p: &str| {
        if let Ok(d) = std::fs::read_dir("/dev/shm") {
            for e in d.flatten() {
                if e.file_name().to_string_lossy().starts_with(p) {
                    let _ = std::fs::remove_file(e.path());
                }
            }
        }
    };
    let r = (|| {
        costs::<ipc::Service>("default event", &format!("{base}c1_"), n * 5)?;
        costs::<SemService>("semaphore event", &format!("{base}c2_"), n * 5)?;
        // Alternated, so both see the same host.
        for round in 0..2 {
            wake::<ipc::Service>(
                "default event",
                &format!("{base}w1{round}_"),
                "default",
                n / 2,
                cpu,
            )?;
            wake::<SemService>(
                "semaphore event",
                &format!("{base}w2{round}_"),
                "sem",
                n / 2,
                cpu,
            )?;
        }
        Ok(())
    })();
    clean(&base);
    r
}

fn main() -> ExitCode {
    match run() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("ipc_event_path: {e}");
            ExitCode::FAILURE
        }
    }
}
