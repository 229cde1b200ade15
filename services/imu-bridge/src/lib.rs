//! The teacher's suit from the lab's network (docs/imu-network.md).
//!
//! A process of its own, off the realtime cores (`REALTIME = false`): the
//! network never touches the realtime core. It receives the suit's UDP
//! datagrams, or its ROS 1 `sensor_msgs/Imu` per sensor (assembled by hub
//! time, [`tandem_imu_net::assemble`]), checks each sample ([`tandem_imu_net::intake`]: refused, duplicate,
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
use std::sync::mpsc::Receiver;

use tandem_config::ImuSourceKind;
use tandem_contract::codes::{ServiceId, ServiceState, fault};
use tandem_contract::sample::{ImuSample, Status};
use tandem_contract::topic;
use tandem_imu_net::ImuMessage;
use tandem_imu_net::assemble::{Assembled, Assembler};
use tandem_imu_net::intake::Intake;
use tandem_imu_net::udp::Datagram;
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

/// How long `wait` blocks for per-sensor messages at most, so an open
/// sample's bounded wait is judged in time.
const MESSAGE_WAIT: std::time::Duration = std::time::Duration::from_millis(2);

/// A ROS subscription, kept for as long as the bridge runs (its threads
/// stop on drop).
#[allow(dead_code)]
enum Subscription {
    Ros1(tandem_ros1_imu::Ros1Subscription),
    Ros2(tandem_ros2_imu::Ros2Subscription),
}

/// Where the samples come from.
enum Input {
    Udp(UdpSocket),
    /// Per-sensor messages from the transport's own thread (ROS 1 or ROS 2).
    Ros {
        _sub: Box<Subscription>,
        rx: Receiver<ImuMessage>,
        /// A message taken by `wait`, for the next step.
        waiting: Option<ImuMessage>,
        assembler: Box<Assembler>,
    },
}

pub struct Bridge {
    input: Input,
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

fn open_input(imu: &tandem_config::Imu) -> Result<Input, String> {
    match imu.source {
        ImuSourceKind::Ros1 | ImuSourceKind::Ros2 => {
            let (tx, rx) = std::sync::mpsc::sync_channel::<ImuMessage>(4096);
            // A full queue means the bridge is behind: the message is dropped.
            let send = move |m| {
                let _ = tx.try_send(m);
            };
            let sub = if imu.source == ImuSourceKind::Ros1 {
                let cfg = tandem_ros1_imu::Ros1Config {
                    master_uri: imu.ros1.master_uri.clone(),
                    topic: imu.ros1.topic.clone(),
                    ..tandem_ros1_imu::Ros1Config::default()
                };
                let sub = tandem_ros1_imu::subscribe(&cfg, send)
                    .map_err(|e| format!("imu-bridge: {e}"))?;
                eprintln!(
                    "imu-bridge: taking the suit's sensor_msgs/Imu on ROS 1 topic {}",
                    cfg.topic
                );
                Box::new(Subscription::Ros1(sub))
            } else {
                let cfg = tandem_ros2_imu::Ros2Config::from_config(&imu.ros2);
                let sub = tandem_ros2_imu::subscribe(&cfg, send)
                    .map_err(|e| format!("imu-bridge: {e}"))?;
                eprintln!(
                    "imu-bridge: taking the suit's sensor_msgs/msg/Imu on ROS 2 topic {} (domain {})",
                    cfg.topic, cfg.domain_id
                );
                Box::new(Subscription::Ros2(sub))
            };
            Ok(Input::Ros {
                _sub: sub,
                rx,
                waiting: None,
                assembler: Box::new(Assembler::new(
                    imu.segments.frame_ids.clone(),
                    imu.rate_hz,
                    (imu.segments.max_wait_ms * 1e6) as u64,
                )),
            })
        }
        _ => {
            let address = &imu.udp.address;
            let socket = UdpSocket::bind(address).map_err(|e| {
                format!(
                    "imu-bridge: cannot listen on {address}: {e}; free the port or set [imu.udp] address"
                )
            })?;
            socket
                .set_nonblocking(true)
                .map_err(|e| format!("imu-bridge: {e}"))?;
            eprintln!("imu-bridge: taking the suit's datagrams on {address}");
            Ok(Input::Udp(socket))
        }
    }
}

impl Bridge {
    /// What arrived since the last step, as six-sensor samples with their
    /// receive times.
    fn take_samples(&mut self) -> Vec<(Datagram, u64)> {
        let mut samples = Vec::new();
        match &mut self.input {
            Input::Udp(socket) => {
                let mut buf = [0u8; 1024];
                while let Ok(n) = socket.recv(&mut buf) {
                    let recv_ns = monotonic_ns();
                    match tandem_imu_net::udp::parse(&buf[..n]) {
                        Ok(d) => samples.push((d, recv_ns)),
                        Err(e) => {
                            self.intake.counters.refused += 1;
                            if !self.refusal_said {
                                self.refusal_said = true;
                                eprintln!(
                                    "imu-bridge: dropped a datagram: {e} (further ones are counted in rejected_inputs)"
                                );
                            }
                        }
                    }
                }
            }
            Input::Ros {
                rx,
                waiting,
                assembler,
                ..
            } => {
                let take = |a: Assembled, samples: &mut Vec<(Datagram, u64)>| match a {
                    Assembled::Sample(d, recv_ns) => samples.push((d, recv_ns)),
                    Assembled::Unmapped(id) => eprintln!(
                        "imu-bridge: a sensor_msgs/Imu of frame_id `{id}` is not in [imu.segments] frame_ids: counted and dropped, never guessed"
                    ),
                    Assembled::Pending => {}
                };
                let first = waiting.take();
                for m in first
                    .into_iter()
                    .chain(std::iter::from_fn(|| rx.try_recv().ok()))
                {
                    take(assembler.push(&m), &mut samples);
                }
                take(assembler.poll(monotonic_ns()), &mut samples);
            }
        }
        samples
    }
}

impl Service for Bridge {
    const NAME: &'static str = "imu-bridge";
    const ID: ServiceId = ServiceId::ImuBridge;
    const REALTIME: bool = false;

    fn create(shell: &Shell, _options: &ExtraArgs) -> Result<Bridge, String> {
        let input = open_input(&shell.config.imu)?;
        let out = shell
            .ipc
            .publisher::<ImuSample>(&topic::IMU_RAW)
            .map_err(|e| {
                format!(
                    "imu-bridge: {e}; is the simulated suit publishing? with a network imu.source it must not"
                )
            })?;
        Ok(Bridge {
            input,
            out,
            intake: Intake::new(),
            nominal_hz: shell.config.imu.rate_hz,
            last_recv_ns: None,
            rate_off: false,
            refusal_said: false,
            publish_failures: 0,
        })
    }

    /// Until input arrives, at most [`IDLE_WAIT`] (per-sensor messages:
    /// [`MESSAGE_WAIT`], so an open sample's bounded wait ends in time).
    fn wait(&mut self) {
        match &mut self.input {
            Input::Udp(socket) => {
                let mut fds = libc::pollfd {
                    fd: socket.as_raw_fd(),
                    events: libc::POLLIN,
                    revents: 0,
                };
                // SAFETY: one pollfd we own, for the call's duration.
                unsafe { libc::poll(&mut fds, 1, IDLE_WAIT.as_millis() as libc::c_int) };
            }
            Input::Ros { rx, waiting, .. } => {
                if waiting.is_none() {
                    *waiting = rx.recv_timeout(MESSAGE_WAIT).ok();
                }
            }
        }
    }

    fn step(&mut self, _now_ns: u64, latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let mut published = 0u32;
        for (d, recv_ns) in self.take_samples() {
            let recv_wall_ns = realtime_ns();
            if let Some(sample) = self.intake.on_sample(&d, recv_ns) {
                self.last_recv_ns = Some(recv_ns);
                let hub = d.hub_time_ns;
                if hub >= EPOCH_2001_NS && recv_wall_ns >= hub {
                    latency.record_ns(recv_wall_ns - hub);
                }
                match self.out.publish(sample) {
                    Ok(()) => published += 1,
                    Err(_) => self.publish_failures += 1,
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
        if let Input::Ros { assembler, .. } = &self.input {
            let a = &assembler.counters;
            s.rejected_inputs += a.unmapped + a.duplicates + a.late;
        }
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
        if let Input::Ros { assembler, .. } = &self.input {
            let a = &assembler.counters;
            eprintln!(
                "imu-bridge: {} sensor messages; {} complete samples, {} with sensors absent; unmapped frame_ids {}, duplicates {}, late {}",
                a.messages, a.complete, a.partial, a.unmapped, a.duplicates, a.late
            );
        }
        Ok(())
    }
}
