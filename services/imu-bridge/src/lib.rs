//! The teacher's suit from the lab's network (docs/imu-network.md).
//!
//! A process of its own, off the realtime cores (`REALTIME = false`): the
//! network never touches the realtime core. It receives the suit's UDP
//! datagrams, checks each ([`tandem_imu_net::intake`]: refused, duplicate,
//! late, lost, hub restart, bad quaternion — counted; a bad sensor marked
//! absent), and publishes each six-IMU sample on `tandem/imu_raw`, the path
//! the simulated suit takes: imu-ingest, the calibration and the
//! selector's gap rules run on it unchanged.
//!
//! Timestamps: a sample's `stamp_ns` is its CLOCK_MONOTONIC receive time
//! (the teacher's age counts from there); the hub's own time is kept to
//! measure the transport latency, CLOCK_REALTIME at receipt − hub time,
//! which is meaningful when the hub's clock is synchronised to this host's
//! (NTP/PTP) and is recorded only for hub times on the Unix epoch. Status:
//! `samples`, `rejected_inputs` (refused + duplicate + late + bad
//! quaternions), `latency_us` the transport latency, `detail.rate_hz` and
//! `detail.age_ms`; a rate more than 10 % off `imu.rate_hz` is one line on
//! stderr when it starts and when it ends.
use std::net::UdpSocket;
use std::os::fd::AsRawFd;

use tandem_contract::codes::{ServiceId, ServiceState, fault};
use tandem_contract::sample::{ImuSample, Status};
use tandem_contract::topic;
use tandem_imu_net::intake::Intake;
use tandem_ipc::Pub;
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_service::{ExtraArgs, IDLE_WAIT, Service, Shell};

/// A teacher silent this long is reported stale in the bridge's status
/// (the selector judges staleness itself from the samples' stamps).
pub const STALE_AFTER_NS: u64 = 100_000_000;

/// Hub times below this are not on the Unix epoch (before 2001): no
/// transport latency is computed from them.
const EPOCH_2001_NS: u64 = 978_307_200 * 1_000_000_000;

pub struct Bridge {
    socket: UdpSocket,
    out: Pub<ImuSample>,
    intake: Intake,
    nominal_hz: f64,
    last_recv_ns: Option<u64>,
    rate_off: bool,
    refusal_said: bool,
    publish_failures: u64,
}

fn realtime_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}

impl Service for Bridge {
    const NAME: &'static str = "imu-bridge";
    const ID: ServiceId = ServiceId::ImuBridge;
    const REALTIME: bool = false;

    fn create(shell: &Shell, _options: &ExtraArgs) -> Result<Bridge, String> {
        let address = &shell.config.imu.udp.address;
        let socket = UdpSocket::bind(address).map_err(|e| {
            format!("imu-bridge: cannot listen on {address}: {e}; free the port or set [imu.udp] address")
        })?;
        socket
            .set_nonblocking(true)
            .map_err(|e| format!("imu-bridge: {e}"))?;
        let out = shell
            .ipc
            .publisher::<ImuSample>(&topic::IMU_RAW)
            .map_err(|e| {
                format!("imu-bridge: {e}; is the simulated suit publishing? with imu.source = \"udp\" it must not")
            })?;
        eprintln!("imu-bridge: taking the suit's datagrams on {address}");
        Ok(Bridge {
            socket,
            out,
            intake: Intake::new(),
            nominal_hz: shell.config.imu.rate_hz,
            last_recv_ns: None,
            rate_off: false,
            refusal_said: false,
            publish_failures: 0,
        })
    }

    /// Until a datagram arrives, at most [`IDLE_WAIT`].
    fn wait(&mut self) {
        let mut fds = libc::pollfd {
            fd: self.socket.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one pollfd we own, for the call's duration.
        unsafe { libc::poll(&mut fds, 1, IDLE_WAIT.as_millis() as libc::c_int) };
    }

    fn step(&mut self, _now_ns: u64, latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let mut buf = [0u8; 1024];
        let mut published = 0u32;
        loop {
            let n = match self.socket.recv(&mut buf) {
                Ok(n) => n,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(_) => break,
            };
            let recv_ns = monotonic_ns();
            let recv_wall_ns = realtime_ns();
            match self.intake.on_datagram(&buf[..n], recv_ns) {
                Ok(Some(sample)) => {
                    self.last_recv_ns = Some(recv_ns);
                    let hub = self.intake.last_hub_time_ns;
                    if hub >= EPOCH_2001_NS && recv_wall_ns >= hub {
                        latency.record_ns(recv_wall_ns - hub);
                    }
                    match self.out.publish(sample) {
                        Ok(()) => published += 1,
                        Err(_) => self.publish_failures += 1,
                    }
                }
                Ok(None) => {}
                Err(e) => {
                    if !self.refusal_said {
                        self.refusal_said = true;
                        eprintln!(
                            "imu-bridge: dropped a datagram: {e} (further ones are counted in rejected_inputs)"
                        );
                    }
                }
            }
        }
        let off = self.intake.counters.samples > 2 * self.nominal_hz as u64
            && self.intake.rate.off(self.nominal_hz);
        if off != self.rate_off {
            self.rate_off = off;
            eprintln!(
                "imu-bridge: the suit's rate is {:.0} Hz, {} 10 % of imu.rate_hz = {:.0} Hz",
                self.intake.rate.hz(),
                if off { "more than" } else { "back within" },
                self.nominal_hz
            );
        }
        let stale = self
            .last_recv_ns
            .is_none_or(|t| monotonic_ns().saturating_sub(t) > STALE_AFTER_NS);
        Some(if stale {
            ServiceState::Degraded
        } else if published > 0 || self.last_recv_ns.is_some() {
            ServiceState::Active
        } else {
            ServiceState::Starting
        })
    }

    fn fill_status(&self, s: &mut Status) {
        let c = &self.intake.counters;
        s.samples = c.samples;
        s.rejected_inputs = c.refused + c.duplicates + c.reordered + c.bad_quaternions;
        s.detail.rate_hz = self.intake.rate.hz() as f32;
        let age = self.last_recv_ns.map_or(f32::INFINITY, |t| {
            monotonic_ns().saturating_sub(t) as f32 * 1e-6
        });
        s.detail.age_ms = age;
        s.faults = if age * 1e6 > STALE_AFTER_NS as f32 {
            fault::TEACHER_STALE
        } else {
            0
        };
    }

    fn stop(&mut self, _shell: &mut Shell) -> Result<(), String> {
        let c = &self.intake.counters;
        eprintln!(
            "imu-bridge: {} samples; refused {}, duplicates {}, late {}, lost {}, hub restarts {}, bad quaternions {}, publish failures {}",
            c.samples,
            c.refused,
            c.duplicates,
            c.reordered,
            c.lost,
            c.restarts,
            c.bad_quaternions,
            self.publish_failures
        );
        Ok(())
    }
}
