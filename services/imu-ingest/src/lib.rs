//! tandem-imu-ingest: the teacher's joint angles from the IMU suit.
//!
//! Source ([`ImuSource`]): `imu.source = "sim"` (default) subscribes
//! `tandem/imu_raw` (the simulated suit, or a hub reader publishing the
//! same sample); `imu.source = "replay"` plays the CSV `imu.replay_file`
//! (or the file named by [`REPLAY_ENV`], which overrides the config),
//! paced by its sample times.
//!
//! Replay CSV: one row per sample,
//! `t_s,seq,present,q0w,q0x,q0y,q0z,…,q5w,q5x,q5y,q5z` — 27 columns: time
//! of the sample in s (any origin; increasing), the 200 Hz sequence number,
//! the present mask (decimal, bit s = IMU s delivered), then each IMU's
//! orientation quaternion sensor → world (w, x, y, z; world x forward, y
//! left, z up) in the order right thigh, shank, foot, left thigh, shank,
//! foot. Blank lines, lines starting with `#`, and a first line that does
//! not start with a number (a column header) are skipped. The first row
//! plays at start; each row plays when its time since the first row has
//! passed, stamped with that time. At the end of the file the source falls
//! silent (the selector then fades a live teacher to transparent).
//!
//! Step: [`ImuToJoints`], with a standing calibration from the first
//! `imu.calibration_samples` samples that have all six IMUs present.
//! While it accumulates, `TeacherAngles.valid` is 0 (the teacher's angles
//! are not yet meaningful). If the calibration is refused (teacher moved,
//! offset too large) the teacher stays invalid — the selector renders the
//! exoskeleton transparent — and a new collection starts (the teacher is
//! asked to stand still again) until one is accepted; meanwhile the status
//! has `fault::DEVICE_FAULT` and the first refusal is one line on stderr.
//!
//! Mounting: `[imu.mounting]` gives each IMU's mount axis on its segment
//! and the hub world's heading of the walking direction ([`mounting`]).
//!
//! Calibration on demand (`tandem calibrate`, command `Calibrate`): a new
//! collection on the live stream while the teacher stands still. The
//! teacher is invalid (the exoskeleton transparent) while it collects; if
//! it is refused, the calibration accepted before stays in use. A suit
//! silent for [`SILENT_NS`] refuses the command (`Unavailable`). The status
//! detail carries the phase, the offsets in use, the counts accepted and
//! refused, and the last refusal.
use std::time::Duration;

use tandem_contract::codes::fault;
use tandem_contract::codes::{
    CalibrationPhase, CommandKind, CommandResult, ServiceId, ServiceState,
};
use tandem_contract::sample::{Header, ImuSample, OperatorCommand, Stage, Status, TeacherAngles};
pub use tandem_control::imu::CalibrationState;
use tandem_control::imu::{CalibrationError, ImuToJoints, Mounting, StandingCalibration};
use tandem_ipc::{IpcError, Pub, Sub};
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_service::{ExtraArgs, IDLE_WAIT, Reply, Service, Shell, active_if};

/// A suit silent this long refuses a `Calibrate` (nothing to calibrate on).
pub const SILENT_NS: u64 = 200_000_000;

/// The suit's mounting from `[imu.mounting]`; an error names the key and the fix.
pub fn mounting(imu: &tandem_config::Imu) -> Result<Mounting, String> {
    let m = &imu.mounting;
    Mounting::new(m.axes(), m.heading_deg.to_radians()).map_err(|e| format!("[imu.mounting]: {e}"))
}

/// Environment variable naming a replay CSV (overrides `imu.source`).
pub const REPLAY_ENV: &str = "TANDEM_IMU_REPLAY";
/// Columns of a replay row.
pub const REPLAY_COLUMNS: usize = 3 + 6 * 4;
/// All six IMUs delivered.
pub const ALL_IMUS: u8 = 0x3f;

/// Where IMU samples come from.
pub trait ImuSource {
    /// The next sample due at `now_ns` (CLOCK_MONOTONIC), if any.
    fn next(&mut self, now_ns: u64) -> Option<ImuSample>;
    /// Blocks until a sample may be due or `timeout` passes.
    fn wait(&mut self, now_ns: u64, timeout: Duration);
}

/// The simulated suit (or a hub reader): subscriber of `tandem/imu_raw`.
pub struct SuitSource {
    pub sub: Sub<ImuSample>,
}

impl ImuSource for SuitSource {
    fn next(&mut self, _now_ns: u64) -> Option<ImuSample> {
        self.sub.next()
    }
    fn wait(&mut self, _now_ns: u64, timeout: Duration) {
        self.sub.wait(timeout);
    }
}

/// A recorded CSV played at its own pace (format in the crate docs).
pub struct ReplaySource {
    rows: Vec<ImuSample>,
    next: usize,
    /// CLOCK_MONOTONIC time of the first row, ns (set on the first call).
    start_ns: Option<u64>,
}

impl ReplaySource {
    /// Parses `text`; an error names the line and what is wrong with it.
    pub fn parse(text: &str) -> Result<ReplaySource, String> {
        let mut rows = Vec::new();
        let mut t0 = None;
        for (i, line) in text.lines().enumerate() {
            let line = line.trim();
            if line.is_empty() || line.starts_with('#') {
                continue;
            }
            if i == 0 && !line.starts_with(|c: char| c.is_ascii_digit() || c == '-' || c == '.') {
                continue;
            }
            let f: Vec<&str> = line.split(',').map(str::trim).collect();
            if f.len() != REPLAY_COLUMNS {
                return Err(format!(
                    "line {}: {} columns, expected {REPLAY_COLUMNS} (t_s,seq,present,q0w,q0x,q0y,q0z,…,q5z)",
                    i + 1,
                    f.len()
                ));
            }
            let bad = |what: &str| format!("line {}: {what} is not a number", i + 1);
            let t_s: f64 = f[0].parse().map_err(|_| bad("t_s"))?;
            if !t_s.is_finite() {
                return Err(bad("t_s"));
            }
            let seq: u64 = f[1].parse().map_err(|_| bad("seq"))?;
            let present: u8 = f[2].parse().map_err(|_| bad("present (0..=63)"))?;
            let t0 = *t0.get_or_insert(t_s);
            if t_s < t0
                || rows
                    .last()
                    .is_some_and(|r: &ImuSample| (t_s - t0) * 1e9 < r.stamp_ns as f64)
            {
                return Err(format!(
                    "line {}: t_s goes back in time; sort the rows by t_s",
                    i + 1
                ));
            }
            let mut quat = [[0.0; 4]; 6];
            for (k, q) in quat.iter_mut().flatten().enumerate() {
                *q = f[3 + k]
                    .parse()
                    .map_err(|_| bad("a quaternion component"))?;
            }
            rows.push(ImuSample {
                header: Header::new(seq, 0),
                // Relative to the first row until played.
                stamp_ns: ((t_s - t0) * 1e9).round() as u64,
                seq,
                present,
                reserved: [0; 7],
                quat,
                gyro_rad_s: [[0.0; 3]; 6],
                accel_m_s2: [[0.0; 3]; 6],
            });
        }
        if rows.is_empty() {
            return Err("no samples: the file has no data rows".into());
        }
        Ok(ReplaySource {
            rows,
            next: 0,
            start_ns: None,
        })
    }

    pub fn len(&self) -> usize {
        self.rows.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    /// Every row played.
    pub fn finished(&self) -> bool {
        self.next >= self.rows.len()
    }
}

impl ImuSource for ReplaySource {
    fn next(&mut self, now_ns: u64) -> Option<ImuSample> {
        let start = *self.start_ns.get_or_insert(now_ns);
        let row = self.rows.get(self.next)?;
        let due = start + row.stamp_ns;
        if now_ns < due {
            return None;
        }
        self.next += 1;
        let mut s = *row;
        s.stamp_ns = due;
        s.header = Header::new(s.seq, due);
        Some(s)
    }

    fn wait(&mut self, now_ns: u64, timeout: Duration) {
        let until = match (self.start_ns, self.rows.get(self.next)) {
            (Some(start), Some(row)) => {
                (start + row.stamp_ns).min(now_ns + timeout.as_nanos() as u64)
            }
            (None, Some(_)) => now_ns,
            _ => now_ns + timeout.as_nanos() as u64,
        };
        tandem_rt::clock::sleep_until_ns(until);
    }
}

/// IMU samples → calibrated teacher angles.
pub struct Ingest {
    imu: StandingCalibration,
    need: usize,
    cycles: u64,
    /// Calibrations refused so far.
    refusals: u64,
    /// The last refusal, for the status.
    last_refusal: Option<CalibrationError>,
    /// Stamp of the last sample, ns (CLOCK_MONOTONIC).
    last_sample_ns: Option<u64>,
}

impl Ingest {
    /// `samples` all-present samples for the standing calibration, accepted
    /// when no joint's spread exceeds `max_spread_rad`; the suit mounted as
    /// `mounting`.
    pub fn new(mounting: Mounting, samples: usize, max_spread_rad: f64) -> Ingest {
        Ingest {
            imu: StandingCalibration::with_mounting(mounting, samples, max_spread_rad),
            need: samples.max(1),
            cycles: 0,
            refusals: 0,
            last_refusal: None,
            last_sample_ns: None,
        }
    }

    /// A new standing calibration on the live stream, unless the suit has
    /// been silent for [`SILENT_NS`] at `now_ns` (`Unavailable`).
    pub fn recalibrate(&mut self, now_ns: u64) -> Reply {
        let live = self
            .last_sample_ns
            .is_some_and(|t| now_ns.saturating_sub(t) < SILENT_NS);
        if live {
            self.imu.recalibrate();
        }
        Reply::done_or(live, CommandResult::Unavailable)
    }

    /// An operator command: `Calibrate` is this service's.
    pub fn on_command(&mut self, c: &OperatorCommand, now_ns: u64) -> Reply {
        match CommandKind::from_u8(c.kind) {
            Some(CommandKind::Calibrate) => self.recalibrate(now_ns),
            _ => Reply::IGNORED,
        }
    }

    pub fn calibration(&self) -> &CalibrationState {
        self.imu.state()
    }

    pub fn converter(&self) -> &ImuToJoints {
        self.imu.converter()
    }

    /// Calibrations refused so far.
    pub fn refusals(&self) -> u64 {
        self.refusals
    }

    /// One IMU sample → teacher angles (header stamped by the caller).
    /// Returns the refusal when a collection is refused.
    pub fn step(&mut self, s: &ImuSample) -> (TeacherAngles, Option<CalibrationError>) {
        self.cycles += 1;
        self.last_sample_ns = Some(s.stamp_ns);
        let mut refused = None;
        let collecting = self.imu.collecting();
        // The sample that completes a calibration was converted before it.
        let calibrated = self.imu.state() == &CalibrationState::Done;
        // The teacher is asked to stand still until the calibration is done.
        let (theta, valid) = self.imu.step(&s.quat, s.present, true);
        if collecting && self.imu.collected() >= self.need {
            refused = self.imu.finish().err();
            self.refusals += refused.is_some() as u64;
            self.last_refusal = refused.or(self.last_refusal);
        }
        let t = TeacherAngles {
            header: s.header,
            theta_rad: theta,
            sample_ns: s.stamp_ns,
            seq: s.seq,
            // Angles are not meaningful before a calibration is accepted.
            valid: if calibrated { valid } else { 0 },
            imu_present: s.present,
            reserved: [0; 6],
        };
        (t, refused)
    }

    /// The loop body: every sample due at `clock()` → published teacher
    /// angles stamped [`Stage::ImuIngest`]. Returns how many were published
    /// and a calibration refusal if one happened.
    /// `on_latency` gets each published sample's age, ns: publish time
    /// minus the time the suit took it (the ingest's stage latency).
    pub fn run_once(
        &mut self,
        source: &mut dyn ImuSource,
        out: &Pub<TeacherAngles>,
        clock: impl Fn() -> u64,
        mut on_latency: impl FnMut(u64),
    ) -> (u32, Option<CalibrationError>) {
        let mut n = 0;
        let mut refused = None;
        while let Some(s) = source.next(clock()) {
            let (mut t, r) = self.step(&s);
            refused = refused.or(r);
            let now = clock();
            t.header.stamp(Stage::ImuIngest, now);
            if out.publish(t).is_ok() {
                n += 1;
                on_latency(now.saturating_sub(s.stamp_ns));
            }
        }
        (n, refused)
    }

    pub fn fill_status(&self, s: &mut Status) {
        s.samples = self.cycles;
        s.rejected_inputs = self.imu.converter().rejected_segments();
        s.faults = match self.imu.state() {
            CalibrationState::Done => 0,
            // Refused at start, or collecting again after such a refusal.
            _ if self.refusals > 0 && !self.imu.has_fallback() => fault::DEVICE_FAULT,
            _ => 0,
        };
        let d = &mut s.detail;
        let phase = match self.imu.state() {
            CalibrationState::Done => CalibrationPhase::Done,
            CalibrationState::Refused(_) => CalibrationPhase::Refused,
            CalibrationState::Collecting(_) if self.imu.has_fallback() => {
                CalibrationPhase::Recollecting
            }
            CalibrationState::Collecting(_) => CalibrationPhase::Collecting,
        };
        d.calibration_phase = phase.code();
        let offsets = self.imu.converter().calibration().offset_rad();
        d.calibration_offset_rad = offsets.map(|o| o as f32);
        let (accepted, refused) = self.imu.outcomes();
        d.calibrations_accepted = accepted;
        d.calibrations_refused = refused;
        d.calibration_collected = self.imu.collected().min(u16::MAX as usize) as u16;
        d.calibration_needed = self.need.min(u16::MAX as usize) as u16;
        if let Some(e) = self.last_refusal {
            let (code, joint, value, limit) = e.to_wire();
            d.calibration_refusal = code;
            d.calibration_refusal_joint = joint;
            d.calibration_refusal_rad = [value, limit];
        }
    }
}

/// Opens the configured source: the replay file of [`REPLAY_ENV`] or
/// `imu.replay_file` when `imu.source = "replay"`, else the suit topic.
pub fn open_source(
    ipc: &tandem_ipc::Ipc,
    config: &tandem_config::Config,
) -> Result<Box<dyn ImuSource>, String> {
    let replay = std::env::var(REPLAY_ENV).ok().or_else(|| {
        (config.imu.source == tandem_config::ImuSourceKind::Replay)
            .then(|| config.imu.replay_file.clone())
    });
    // The config admits only the sources read here: a replay file, else the suit topic.
    match replay {
        Some(path) => {
            let text = std::fs::read_to_string(&path).map_err(|e| {
                format!("cannot read the IMU replay file `{path}`: {e}; set imu.replay_file (or {REPLAY_ENV}) to a CSV of t_s,seq,present,q0w..q5z")
            })?;
            let r =
                ReplaySource::parse(&text).map_err(|e| format!("IMU replay file `{path}`: {e}"))?;
            Ok(Box::new(r))
        }
        None => {
            let sub = ipc
                .subscriber::<ImuSample>(&tandem_contract::topic::IMU_RAW)
                .map_err(|e: IpcError| e.to_string())?;
            Ok(Box::new(SuitSource { sub }))
        }
    }
}

/// The service: the source, the step and the output.
pub struct ImuIngest {
    pub source: Box<dyn ImuSource>,
    pub out: Pub<TeacherAngles>,
    pub ingest: Ingest,
}

impl Service for ImuIngest {
    const NAME: &'static str = "imu-ingest";
    const ID: ServiceId = ServiceId::ImuIngest;

    fn create(shell: &Shell, _options: &ExtraArgs) -> Result<Self, String> {
        let source =
            open_source(&shell.ipc, &shell.config).map_err(|e| format!("imu-ingest: {e}"))?;
        let out = shell
            .ipc
            .publisher::<TeacherAngles>(&tandem_contract::topic::TEACHER_ANGLES)
            .map_err(|e| format!("imu-ingest: {e}"))?;
        let imu = &shell.config.imu;
        let ingest = Ingest::new(
            mounting(imu).map_err(|e| format!("imu-ingest: {e}"))?,
            imu.calibration_samples as usize,
            imu.calibration_max_spread_deg.to_radians(),
        );
        Ok(ImuIngest {
            source,
            out,
            ingest,
        })
    }

    fn wait(&mut self) {
        self.source.wait(monotonic_ns(), IDLE_WAIT);
    }

    fn on_command(&mut self, c: &OperatorCommand) -> Reply {
        self.ingest.on_command(c, monotonic_ns())
    }

    fn step(&mut self, _now_ns: u64, latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let (n, refused) =
            self.ingest
                .run_once(self.source.as_mut(), &self.out, monotonic_ns, |ns| {
                    latency.record_ns(ns)
                });
        if let Some(e) = refused
            && self.ingest.refusals() == 1
        {
            // Once: the status carries it from then on.
            eprintln!(
                "imu-ingest: standing calibration refused: {e}; the teacher stays invalid (the exoskeleton transparent) until one is accepted: ask the teacher to stand still"
            );
        }
        active_if(n)
    }

    fn fill_status(&self, s: &mut Status) {
        self.ingest.fill_status(s);
    }
}
