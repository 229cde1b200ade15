//! A test's own view of the samples of the processes it started.
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use tandem_contract::codes::ServiceId;
use tandem_contract::sample::Status;

/// A node in a fixture's installation that keeps the latest status of
/// every service ([`crate::Fixture::observer`]).
pub struct Observer {
    ipc: tandem_ipc::Ipc,
    status: tandem_ipc::Sub<Status>,
    latest: BTreeMap<u8, Status>,
}

impl Observer {
    pub(crate) fn new(ipc: tandem_ipc::Ipc) -> Observer {
        let status = ipc
            .subscriber(&tandem_contract::topic::STATUS)
            .expect("the observer subscribes to status");
        Observer {
            ipc,
            status,
            latest: BTreeMap::new(),
        }
    }

    /// The observer's node, for subscribers and publishers of other topics.
    pub fn ipc(&self) -> &tandem_ipc::Ipc {
        &self.ipc
    }

    /// Polls statuses until `pred` holds for service `id`'s latest one,
    /// at most `timeout`; returns it.
    pub fn wait_status(
        &mut self,
        id: ServiceId,
        timeout: Duration,
        pred: impl Fn(&Status) -> bool,
    ) -> Option<Status> {
        let until = Instant::now() + timeout;
        loop {
            while let Some(s) = self.status.next() {
                self.latest.insert(s.service, s);
            }
            if let Some(s) = self.latest.get(&id.code())
                && pred(s)
            {
                return Some(*s);
            }
            if Instant::now() > until {
                return None;
            }
            std::thread::sleep(Duration::from_millis(5));
        }
    }

    /// The latest status seen of `id`.
    pub fn status(&mut self, id: ServiceId) -> Option<Status> {
        self.wait_status(id, Duration::from_millis(0), |_| true)
    }
}

impl Observer {
    /// For `hold`: can-io never active and the simulated device never
    /// driven by duty — the motors held until the operator resumes. `what`
    /// and `run`'s output name a failure.
    pub fn assert_held(&mut self, run: &crate::Proc, hold: std::time::Duration, what: &str) {
        use tandem_contract::codes::{ServiceId, ServiceState};
        let until = std::time::Instant::now() + hold;
        let mut seen = 0;
        while std::time::Instant::now() < until {
            if let Some(c) = self.wait_status(
                ServiceId::CanIo,
                std::time::Duration::from_millis(20),
                |_| true,
            ) {
                assert!(
                    c.state != ServiceState::Active.code(),
                    "{what}: can-io active without resume:\n{}",
                    run.output()
                );
                seen += 1;
            }
            if let Some(s) = self.status(ServiceId::Sim) {
                assert_eq!(
                    s.detail.duty_joints,
                    0,
                    "{what}: the device was driven without resume:\n{}",
                    run.output()
                );
            }
        }
        assert!(seen > 0, "{what}: no can-io status while holding");
    }
}
