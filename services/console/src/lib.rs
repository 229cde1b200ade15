//! `tandem-console`: the operator console (docs/console.md). A live page
//! for the therapist — teacher and student joints moving together, the
//! interaction torque, the stance, the mode and profile, per-joint
//! impedance with its magnitude curve before it is applied, an e-stop and
//! a resume, every service's state — and a Foxglove stream of every topic
//! for the researcher, both from this one process.
//!
//! Why it cannot stall the pipeline: it runs SCHED_OTHER off the realtime
//! cores (its plan entry's CPU, else the recorder's rule); it only subscribes, and every topic
//! overwrites a slow subscriber's oldest sample (iceoryx2 safe overflow),
//! so a console that falls behind loses samples (counted), the publishers
//! never wait. Inside, the service loop copies samples into bounded rings
//! ([`model`]); one producer thread turns them into events and offers
//! each to every page's bounded queue without waiting: a page that does
//! not read has its events dropped and counted, and stalls only its own
//! connection thread. It sends nothing but operator commands, each through
//! the CLI's validation and path (`tandem_supervisor::ops`).
pub mod api;
pub mod foxglove;
pub mod http;
pub mod model;

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::thread::JoinHandle;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_contract::sample::Status;
use tandem_record::pipeline::Sample;
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_service::{ExtraArgs, Service, Shell};
use tandem_supervisor::ops::{self, SetCommand};

use crate::api::App;
use crate::http::Server;
use tandem_recorder::Ports;

/// How long the intake sleeps between polls of the topics (the smallest
/// queue, 4 samples of a 200 Hz topic, lasts 20 ms).
const POLL: Duration = Duration::from_millis(2);

/// `tandem-console [--config FILE] [--sim true]`.
pub struct Console {
    app: Arc<App>,
    ports: Ports,
    server: Option<Server>,
    producer: Option<JoinHandle<()>>,
    foxglove: Option<foxglove::Stream>,
    received: u64,
}

/// The `--config` value on the command line, for a recorder started from
/// the page.
fn config_arg() -> Option<String> {
    let args: Vec<String> = std::env::args().collect();
    args.iter()
        .position(|a| a == "--config")
        .and_then(|i| args.get(i + 1).cloned())
}

/// The address of `[console] bind`, and whether serving there is allowed.
pub fn listen_addr(c: &tandem_config::ConsoleSection) -> Result<SocketAddr, String> {
    let addr: SocketAddr = c.bind.parse().map_err(|_| {
        format!(
            "tandem-console: [console] bind `{}` is not host:port; give e.g. 127.0.0.1:8080",
            c.bind
        )
    })?;
    http::check_access(&addr, &c.token, !c.tls_cert.is_empty())?;
    Ok(addr)
}

/// Once trajectory and impedance report, requests the configured mode and
/// profile (`tandem run --sim`: the page shows the interaction at once).
fn request_sim_interaction(app: Arc<App>) {
    let want = [ServiceId::Trajectory, ServiceId::Impedance];
    let until = std::time::Instant::now() + Duration::from_secs(20);
    while std::time::Instant::now() < until && !app.stopping.load(Ordering::Relaxed) {
        let up = {
            let m = app.model();
            let now = monotonic_ns();
            want.iter()
                .all(|id| m.fresh(now).any(|s| s.service == id.code()))
        };
        if up {
            let c = &app.config.console;
            for s in [
                SetCommand::Profile {
                    name: c.sim_profile.clone(),
                },
                SetCommand::Mode {
                    mode: c.sim_mode.clone(),
                },
            ] {
                match ops::set_line(&app.config, &s) {
                    Ok(l) => eprintln!("console: {l}"),
                    Err(e) => eprintln!("console: {e}"),
                }
            }
            return;
        }
        std::thread::sleep(Duration::from_millis(100));
    }
    eprintln!(
        "console: trajectory and impedance did not report within 20 s; the run stays in its start mode (`tandem set mode imu` changes it)"
    );
}

impl Service for Console {
    const NAME: &'static str = "console";
    const ID: ServiceId = ServiceId::Console;
    const OPTIONS: &'static [&'static str] = &["--sim"];
    /// SCHED_OTHER on a CPU no realtime service uses.
    const REALTIME: bool = false;

    fn create(shell: &Shell, options: &ExtraArgs) -> Result<Self, String> {
        let config = shell.config.clone();
        let sim = match options.get("--sim") {
            None | Some("false") => false,
            Some("true") => true,
            Some(v) => return Err(format!("tandem-console: --sim `{v}`: give true or false")),
        };
        let addr = listen_addr(&config.console)?;
        let tls = match config.console.tls_cert.is_empty() {
            true => None,
            false => Some(http::tls_config(
                &config.console.tls_cert,
                &config.console.tls_key,
            )?),
        };
        // SAFETY: sysconf with a constant name.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
        // Its own CPU when the plan names one ([realtime.services.console]),
        // else the recorder's rule: the CPUs no realtime service uses.
        let cpus = match config.realtime.services.get("console") {
            Some(s) if s.cpu < online => Some(vec![s.cpu]),
            _ => tandem_recorder::recorder_cpus(&config, online),
        };
        eprintln!(
            "{}",
            tandem_recorder::apply_off_realtime(cpus.as_deref()).replace("recorder", "console")
        );
        let ports = Ports::open(&shell.ipc).map_err(|e| format!("tandem-console: {e}"))?;
        let scheme = if tls.is_some() { "https" } else { "http" };
        let max = config.console.max_clients as usize;
        let app = Arc::new(App::new(config, config_arg(), sim));
        let a = app.clone();
        let handler: http::Handler =
            Arc::new(move |conn, peer| api::serve_connection(&a, conn, peer));
        let server = Server::start(addr, tls, max, handler)?;
        let a = app.clone();
        let producer = std::thread::Builder::new()
            .name("console-frames".into())
            .spawn(move || a.produce(monotonic_ns))
            .map_err(|e| format!("tandem-console: cannot start the frame thread: {e}"))?;
        let foxglove = foxglove::Stream::start(&app)?;
        eprintln!(
            "console: the page is at {scheme}://{}/{}",
            server.addr,
            match &foxglove {
                Some(f) => format!(
                    "; Foxglove: ws://{} (open it in Foxglove or Lichtblick, layout deploy/foxglove/tandem.json)",
                    f.addr()
                ),
                None => String::new(),
            }
        );
        if sim {
            let a = app.clone();
            let _ = std::thread::Builder::new()
                .name("console-sim-mode".into())
                .spawn(move || request_sim_interaction(a));
        }
        Ok(Console {
            app,
            ports,
            server: Some(server),
            producer: Some(producer),
            foxglove,
            received: 0,
        })
    }

    fn wait(&mut self) {
        std::thread::sleep(POLL);
    }

    /// Every new sample of the plotted topics and every status into the
    /// model; every sample of every topic to the Foxglove stream.
    fn step(&mut self, _now_ns: u64, _latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let (p, fox) = (&self.ports, &self.foxglove);
        let offer = |s: Sample| {
            if let Some(f) = fox {
                f.offer(s);
            }
        };
        let mut n = 0;
        {
            let mut m = self.app.model();
            macro_rules! drain {
                ($sub:expr, $variant:ident, $model:expr) => {
                    while let Some(s) = $sub.next() {
                        #[allow(clippy::redundant_closure_call)]
                        ($model)(&mut m, &s);
                        offer(Sample::$variant(s));
                        n += 1;
                    }
                };
            }
            drain!(p.state, State, |m: &mut model::Model, s| m.student(s));
            drain!(p.teacher, Teacher, |m: &mut model::Model, s| m.teacher(s));
            drain!(p.torque, Torque, |m: &mut model::Model, s| m.torque(s));
            drain!(p.command, Command, |m: &mut model::Model, s| m.stance(s));
            drain!(p.status, Status, |m: &mut model::Model, s: &Status| m
                .status(*s));
            drain!(p.reference, Reference, |_: &mut model::Model, _| {});
            drain!(p.operator, Operator, |_: &mut model::Model, _| {});
            drain!(p.imu, Imu, |_: &mut model::Model, _| {});
            drain!(p.to_device, CanToDevice, |_: &mut model::Model, _| {});
            drain!(p.to_host, CanToHost, |_: &mut model::Model, _| {});
        }
        self.received += n;
        if n > 0
            && let Some(line) = api::poll_recording(&self.app)
        {
            eprintln!("console: {line}");
        }
        Some(ServiceState::Active)
    }

    /// `samples`: taken off the topics; `rejected_inputs`: stream events
    /// and Foxglove messages dropped for slow clients.
    fn fill_status(&self, s: &mut Status) {
        let c = &self.app.counters;
        s.samples = self.received;
        s.rejected_inputs =
            c.stream_dropped.load(Ordering::Relaxed) + c.foxglove_dropped.load(Ordering::Relaxed);
    }

    fn stop(&mut self, _shell: &mut Shell) -> Result<(), String> {
        self.app.stopping.store(true, Ordering::Relaxed);
        if let Some(s) = self.server.take() {
            s.stop();
        }
        if let Some(p) = self.producer.take() {
            let _ = p.join();
        }
        if let Some(f) = self.foxglove.take() {
            f.stop();
        }
        if let Some(line) = api::finish_recording(&self.app) {
            eprintln!("console: {line}");
        }
        let c = &self.app.counters;
        eprintln!(
            "console: stopped; {} samples taken, {} stream events dropped for slow pages, {} Foxglove messages dropped",
            self.received,
            c.stream_dropped.load(Ordering::Relaxed),
            c.foxglove_dropped.load(Ordering::Relaxed)
        );
        Ok(())
    }
}
