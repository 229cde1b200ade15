//! A fixture's deadline: a thread that, should the test still run at the
//! deadline, says which test hung and what was running, tears down every
//! fixture of the test process and aborts it, so a hung test fails instead
//! of stalling the whole run.
use std::io::Write;
use std::sync::Arc;
use std::sync::mpsc::{self, RecvTimeoutError};
use std::thread::JoinHandle;

use crate::fixture::{Inner, live};

pub(crate) struct Watchdog {
    stop: Option<mpsc::Sender<()>>,
    thread: Option<JoinHandle<()>>,
}

impl Watchdog {
    pub fn start(inner: Arc<Inner>) -> Watchdog {
        let (stop, stopped) = mpsc::channel::<()>();
        let thread = std::thread::Builder::new()
            .name(format!("watchdog-{}", inner.tag))
            .spawn(move || {
                if let Err(RecvTimeoutError::Timeout) = stopped.recv_timeout(inner.deadline) {
                    fire(&inner);
                }
            })
            .expect("start the fixture's watchdog");
        Watchdog {
            stop: Some(stop),
            thread: Some(thread),
        }
    }

    /// Called by the fixture's drop: the test ended in time.
    pub fn stop(mut self) {
        drop(self.stop.take());
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn fire(inner: &Inner) -> ! {
    // Straight to the file descriptor: libtest captures `eprintln!` of a
    // test's threads and would never show it, as the process aborts.
    let mut err = std::io::stderr().lock();
    let _ = err.write_all(inner.report().as_bytes());
    let _ = err.flush();
    for f in live() {
        f.teardown();
    }
    let _ = writeln!(
        err,
        "tandem-e2e: every process of the test process's fixtures is stopped; aborting it"
    );
    let _ = err.flush();
    std::process::abort();
}
