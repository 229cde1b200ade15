//! The services' global allocator: small blocks are recycled from a
//! per-thread free list, so a loop that frees what it allocates never
//! reaches the system allocator after its first pass.
//!
//! Why: iceoryx2 0.10 creates a 48-byte reference-counted state for every
//! loaned sample (`SampleMutUninit::new` → `Rc::new`) and frees it on send.
//! Through this allocator that block comes from the thread's free list:
//! O(1), no lock, no syscall, no page fault. Everything else, and any
//! block larger than [`BLOCK`], goes to the system allocator as usual.
//!
//! [`count_system_allocations`] counts the calls that did reach the system
//! allocator on the current thread: the services' allocation tests assert
//! that a warm loop makes none.
use std::alloc::{GlobalAlloc, Layout, System};
use std::cell::Cell;
use std::sync::atomic::{AtomicU64, Ordering};

/// Calls into the system allocator by any thread of the process, ever
/// (relaxed: a statistic, read at exit).
static PROCESS_SYSTEM_CALLS: AtomicU64 = AtomicU64::new(0);

/// Size of a pooled block, bytes; requests up to this size with an
/// alignment up to [`ALIGN`] are pooled.
pub const BLOCK: usize = 64;
/// Alignment of a pooled block.
pub const ALIGN: usize = 16;
/// Blocks kept per thread; beyond this, frees go back to the system.
pub const MAX_FREE: usize = 4096;

/// Installs with `#[global_allocator] static A: PoolAllocator = PoolAllocator;`.
pub struct PoolAllocator;

struct FreeList {
    head: Cell<*mut u8>,
    len: Cell<usize>,
}

thread_local! {
    static FREE: FreeList = const { FreeList { head: Cell::new(core::ptr::null_mut()), len: Cell::new(0) } };
    static SYSTEM_CALLS: Cell<u64> = const { Cell::new(0) };
    static COUNTING: Cell<bool> = const { Cell::new(false) };
    /// Calls into the system allocator by this thread, ever: what
    /// [`SystemAllocMark`] reads.
    static THREAD_SYSTEM_CALLS: Cell<u64> = const { Cell::new(0) };
}

fn block_layout() -> Layout {
    // SAFETY: BLOCK and ALIGN are non-zero, ALIGN is a power of two.
    unsafe { Layout::from_size_align_unchecked(BLOCK, ALIGN) }
}

fn pooled(layout: &Layout) -> bool {
    layout.size() <= BLOCK && layout.align() <= ALIGN
}

fn count_system_call() {
    PROCESS_SYSTEM_CALLS.fetch_add(1, Ordering::Relaxed);
    let _ = THREAD_SYSTEM_CALLS.try_with(|c| c.set(c.get() + 1));
    let _ = COUNTING.try_with(|on| {
        if on.get() {
            let _ = SYSTEM_CALLS.try_with(|c| c.set(c.get() + 1));
        }
    });
}

unsafe impl GlobalAlloc for PoolAllocator {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        if pooled(&layout) {
            let reused = FREE
                .try_with(|f| {
                    let head = f.head.get();
                    if head.is_null() {
                        return None;
                    }
                    // SAFETY: a free block stores the next pointer in its first word.
                    let next = unsafe { *(head as *mut *mut u8) };
                    f.head.set(next);
                    f.len.set(f.len.get() - 1);
                    Some(head)
                })
                .ok()
                .flatten();
            if let Some(p) = reused {
                return p;
            }
            count_system_call();
            // SAFETY: valid non-zero layout.
            return unsafe { System.alloc(block_layout()) };
        }
        count_system_call();
        // SAFETY: forwarded as is.
        unsafe { System.alloc(layout) }
    }

    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        if pooled(&layout) {
            let kept = FREE
                .try_with(|f| {
                    if f.len.get() >= MAX_FREE {
                        return false;
                    }
                    // SAFETY: the block is BLOCK bytes, aligned for a pointer.
                    unsafe { *(ptr as *mut *mut u8) = f.head.get() };
                    f.head.set(ptr);
                    f.len.set(f.len.get() + 1);
                    true
                })
                .unwrap_or(false);
            if !kept {
                // SAFETY: pooled blocks are always allocated with block_layout().
                unsafe { System.dealloc(ptr, block_layout()) };
            }
            return;
        }
        // SAFETY: forwarded as is.
        unsafe { System.dealloc(ptr, layout) }
    }
}

/// A point in a thread's life from which its calls into the system
/// allocator are counted ("since the loop started"). Taking one and reading
/// it never allocates. Only meaningful when [`PoolAllocator`] is the global
/// allocator (otherwise both counts stay 0).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SystemAllocMark {
    thread: u64,
    process: u64,
}

impl SystemAllocMark {
    /// Marks now, on the calling thread.
    pub fn now() -> SystemAllocMark {
        SystemAllocMark {
            thread: THREAD_SYSTEM_CALLS.with(|c| c.get()),
            process: PROCESS_SYSTEM_CALLS.load(Ordering::Relaxed),
        }
    }

    /// Calls into the system allocator made by the calling thread since
    /// the mark (call it on the thread that took the mark).
    pub fn thread_since(&self) -> u64 {
        THREAD_SYSTEM_CALLS.with(|c| c.get()) - self.thread
    }

    /// Calls into the system allocator made by every thread of the process
    /// since the mark.
    pub fn process_since(&self) -> u64 {
        PROCESS_SYSTEM_CALLS.load(Ordering::Relaxed) - self.process
    }
}

/// Runs `f` and returns its result with the number of calls it made into
/// the system allocator on this thread. Only meaningful when
/// [`PoolAllocator`] is the global allocator.
pub fn count_system_allocations<R>(f: impl FnOnce() -> R) -> (R, u64) {
    let before = SYSTEM_CALLS.with(|c| c.get());
    COUNTING.with(|on| on.set(true));
    let r = f();
    COUNTING.with(|on| on.set(false));
    (r, SYSTEM_CALLS.with(|c| c.get()) - before)
}

/// The system allocations of the last of `rounds` calls of `f`: what `f`
/// costs once warm (the pool's free list fills during the first calls).
/// For tests of a loop's publish path; only meaningful when
/// [`PoolAllocator`] is the global allocator.
pub fn warm_system_allocations(rounds: usize, mut f: impl FnMut()) -> u64 {
    let mut last = 0;
    for _ in 0..rounds {
        last = count_system_allocations(&mut f).1;
    }
    last
}

/// The zero-allocation test of a loop body: for every cycle `k` of
/// `cycles`, `prepare(k)` (not counted: the test playing the other
/// processes), then `body(k)` counted, then `check(k, result)`. Panics
/// naming the first cycle from `warm_from` on whose body called the system
/// allocator. Only meaningful when [`PoolAllocator`] is the global
/// allocator.
pub fn assert_warm_cycles_allocate_nothing<R>(
    cycles: core::ops::Range<u64>,
    warm_from: u64,
    mut prepare: impl FnMut(u64),
    mut body: impl FnMut(u64) -> R,
    mut check: impl FnMut(u64, R),
) {
    for k in cycles {
        prepare(k);
        let (r, allocs) = count_system_allocations(|| body(k));
        if k >= warm_from {
            assert_eq!(allocs, 0, "cycle {k}: system allocations in a warm cycle");
        }
        check(k, r);
    }
}
