//! The pool allocator recycles small blocks and counts what reaches the system.
use tandem_rt::pool::{PoolAllocator, SystemAllocMark, count_system_allocations};

#[global_allocator]
static A: PoolAllocator = PoolAllocator;

#[test]
fn a_warm_loop_of_small_boxes_never_reaches_the_system_allocator() {
    // Warm-up: the first pass takes its block from the system (or from a
    // block the harness already freed on this thread).
    let (_, first) = count_system_allocations(|| drop(std::hint::black_box(Box::new([0u8; 48]))));
    assert!(first <= 1);
    let (_, warm) = count_system_allocations(|| {
        for i in 0..10_000u32 {
            let b = std::hint::black_box(std::rc::Rc::new([i; 12]));
            assert_eq!(b[3], i);
        }
    });
    assert_eq!(warm, 0);
}

#[test]
fn large_blocks_still_go_to_the_system_and_are_counted() {
    let (_, n) = count_system_allocations(|| {
        for _ in 0..10 {
            drop(std::hint::black_box(vec![0u8; 4096]));
        }
    });
    assert_eq!(n, 10);
}

#[test]
fn blocks_freed_on_another_thread_stay_valid() {
    let v: Vec<Box<[u64; 4]>> = (0..100).map(|i| Box::new([i; 4])).collect();
    let sum = std::thread::spawn(move || v.into_iter().map(|b| b[0]).sum::<u64>())
        .join()
        .unwrap();
    assert_eq!(sum, (0..100).sum::<u64>());
    let again: Vec<Box<[u64; 4]>> = (0..100).map(|i| Box::new([i * 2; 4])).collect();
    assert_eq!(again[99][3], 198);
}

#[test]
fn recording_latencies_never_allocates() {
    let mut h = tandem_rt::latency::LatencyHistogram::new();
    let (_, n) = count_system_allocations(|| {
        for i in 0..100_000u64 {
            h.record_ns(i * 997 % 50_000_000);
        }
        std::hint::black_box(h.percentiles())
    });
    assert_eq!(n, 0);
    assert_eq!(h.percentiles().count, 100_000);
}

#[test]
fn a_mark_counts_this_threads_and_the_process_system_allocations_since() {
    let mark = SystemAllocMark::now();
    assert_eq!(mark.thread_since(), 0, "taking a mark must not allocate");
    for _ in 0..5 {
        drop(std::hint::black_box(vec![0u8; 8192]));
    }
    assert_eq!(mark.thread_since(), 5);
    // Another thread's allocations count for the process, not for this
    // thread (spawning itself allocates here, hence the difference).
    let here = mark.thread_since();
    let there = SystemAllocMark::now();
    std::thread::spawn(|| {
        for _ in 0..7 {
            drop(std::hint::black_box(vec![0u8; 8192]));
        }
    })
    .join()
    .unwrap();
    assert_eq!(here, 5);
    let others = there.process_since() - there.thread_since();
    assert!(others >= 7, "{others}");
    assert!(mark.process_since() >= 12, "{}", mark.process_since());
}
