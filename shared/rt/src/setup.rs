//! The realtime setup of a service process, from its config entry:
//! SCHED_FIFO at a fixed priority, pinned to one CPU, all memory locked
//! (mlockall) and the stack prefaulted, so that the loop never page-faults
//! or migrates. Without the privileges for a step, the step is skipped and
//! reported: the service still runs correctly, with SCHED_OTHER timing.

/// What to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RtPlan {
    /// SCHED_FIFO priority 1..=99; 0 keeps SCHED_OTHER.
    pub priority: u8,
    /// CPU to pin to.
    pub cpu: Option<usize>,
    pub lock_memory: bool,
    /// Stack to touch once at start, KiB.
    pub prefault_stack_kb: u32,
}

/// What was done, and what could not be.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RtReport {
    pub fifo: bool,
    pub pinned: bool,
    pub memory_locked: bool,
    pub stack_prefaulted_kb: u32,
    /// One line per step that could not be done: what and the fix.
    pub warnings: Vec<String>,
}

impl RtReport {
    /// One line for the log: everything held, or what did not.
    pub fn summary(&self, service: &str) -> String {
        if self.warnings.is_empty() {
            format!("{service}: realtime setup complete (SCHED_FIFO, pinned, memory locked)")
        } else {
            format!(
                "{service}: running without full realtime guarantees: {}",
                self.warnings.join("; ")
            )
        }
    }
}

/// Applies the plan to the calling thread (and, for memory, the process).
pub fn apply(plan: &RtPlan) -> RtReport {
    let mut r = RtReport::default();
    if let Some(cpu) = plan.cpu {
        let ids = core_affinity::get_core_ids().unwrap_or_default();
        match ids.into_iter().find(|c| c.id == cpu) {
            Some(id) if core_affinity::set_for_current(id) => r.pinned = true,
            Some(_) => r.warnings.push(format!(
                "could not pin to CPU {cpu} (sched_setaffinity refused); check the service's CPUAffinity"
            )),
            None => r.warnings.push(format!(
                "CPU {cpu} does not exist on this host; set realtime.services.<name>.cpu to an existing CPU"
            )),
        }
    }
    if plan.priority > 0 {
        use thread_priority::*;
        let result = ThreadPriorityValue::try_from(plan.priority.min(99))
            .map_err(|e| e.to_string())
            .and_then(|p| {
                set_thread_priority_and_policy(
                    thread_native_id(),
                    ThreadPriority::Crossplatform(p),
                    ThreadSchedulePolicy::Realtime(RealtimeThreadSchedulePolicy::Fifo),
                )
                .map_err(|e| format!("{e:?}"))
            });
        match result {
            Ok(()) => r.fifo = true,
            Err(_) => r.warnings.push(format!(
                "SCHED_FIFO priority {} refused, running SCHED_OTHER (grant it: LimitRTPRIO=99 in the unit, or `ulimit -r 99`, or run as root)",
                plan.priority
            )),
        }
    }
    if plan.lock_memory {
        // SAFETY: plain syscall with flag constants.
        let rc = unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) };
        if rc == 0 {
            r.memory_locked = true;
        } else {
            r.warnings.push(
                "mlockall refused, memory may page out (grant it: LimitMEMLOCK=infinity in the unit, or `ulimit -l unlimited`)"
                    .to_string(),
            );
        }
    }
    if plan.prefault_stack_kb > 0 {
        prefault_stack(plan.prefault_stack_kb as usize);
        r.stack_prefaulted_kb = plan.prefault_stack_kb;
    }
    r
}

/// Touches `kb` KiB of stack below the caller, 16 KiB per frame, so the
/// pages exist (and are locked) before the loop needs them.
pub fn prefault_stack(kb: usize) {
    #[inline(never)]
    fn touch(remaining: usize) {
        let mut page = [0u8; 16 * 1024];
        // Volatile: the compiler must not drop the otherwise useless stores.
        for i in (0..page.len()).step_by(4096) {
            // SAFETY: in-bounds pointer into a local array.
            unsafe { core::ptr::write_volatile(page.as_mut_ptr().add(i), 1) };
        }
        if remaining > 16 {
            touch(remaining - 16);
        }
        core::hint::black_box(&page);
    }
    touch(kb);
}

/// Major and minor page faults of this process so far (getrusage).
pub fn page_faults() -> (u64, u64) {
    // SAFETY: zeroed rusage is a valid out-parameter.
    let mut u: libc::rusage = unsafe { core::mem::zeroed() };
    // SAFETY: valid pointer.
    unsafe { libc::getrusage(libc::RUSAGE_SELF, &mut u) };
    (u.ru_majflt as u64, u.ru_minflt as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_plan_without_privileges_still_runs_and_says_what_is_missing() {
        // Runs on any machine: each step either succeeds or is reported.
        let plan = RtPlan {
            priority: 10,
            cpu: Some(0),
            lock_memory: false,
            prefault_stack_kb: 64,
        };
        let r = std::thread::spawn(move || apply(&plan)).join().unwrap();
        assert_eq!(r.stack_prefaulted_kb, 64);
        assert_eq!(r.fifo, !r.warnings.iter().any(|w| w.contains("SCHED_FIFO")));
        assert_eq!(r.pinned, !r.warnings.iter().any(|w| w.contains("pin")));
        assert!(r.summary("test").starts_with("test: "));
    }

    #[test]
    fn a_missing_cpu_is_reported_with_the_fix() {
        let plan = RtPlan {
            priority: 0,
            cpu: Some(4096),
            lock_memory: false,
            prefault_stack_kb: 0,
        };
        let r = apply(&plan);
        assert!(!r.pinned);
        assert!(
            r.warnings[0].contains("CPU 4096 does not exist"),
            "{:?}",
            r.warnings
        );
    }
}
