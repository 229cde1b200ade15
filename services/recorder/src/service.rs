//! The recorder as a [`Service`]: off the realtime cores, it drains every
//! topic into the bounded queue of its writer thread each wake, and at
//! stop closes the queue, waits for the writer and completes the file.
use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::thread::JoinHandle;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState, fault};
use tandem_contract::sample::{
    CanBatch, DriveCommand, ImuSample, InteractionTorque, JointState, OperatorCommand, Reference,
    Status, TeacherAngles,
};
use tandem_contract::topic;
use tandem_ipc::{IpcError, Sub};
use tandem_record::McapWriter;
use tandem_record::pipeline::{PIPELINE_CHANNELS, Sample};
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_service::{ExtraArgs, Service, Shell};

use crate::{
    FLUSH_PERIOD_NS, Intake, QUEUE_SAMPLES, apply_off_realtime, counts_metadata, counts_summary,
    recorder_cpus, write_queued,
};

/// How long the intake sleeps between polls of the topics: short against
/// the smallest queue (4 samples of the 200 Hz teacher = 20 ms).
const POLL: Duration = Duration::from_millis(1);

type Writer = McapWriter<BufWriter<File>>;

/// A subscriber of every recorded topic (the console opens the same).
pub struct Ports {
    pub state: Sub<JointState>,
    pub teacher: Sub<TeacherAngles>,
    pub reference: Sub<Reference>,
    pub torque: Sub<InteractionTorque>,
    pub command: Sub<DriveCommand>,
    pub operator: Sub<OperatorCommand>,
    pub status: Sub<Status>,
    pub imu: Sub<ImuSample>,
    pub to_device: Sub<CanBatch>,
    pub to_host: Sub<CanBatch>,
}

impl Ports {
    pub fn open(ipc: &tandem_ipc::Ipc) -> Result<Ports, IpcError> {
        Ok(Ports {
            state: ipc.subscriber(&topic::JOINT_STATE)?,
            teacher: ipc.subscriber(&topic::TEACHER_ANGLES)?,
            reference: ipc.subscriber(&topic::REFERENCE)?,
            torque: ipc.subscriber(&topic::INTERACTION_TORQUE)?,
            command: ipc.subscriber(&topic::DRIVE_COMMAND)?,
            operator: ipc.subscriber(&topic::OPERATOR_COMMAND)?,
            status: ipc.subscriber(&topic::STATUS)?,
            imu: ipc.subscriber(&topic::IMU_RAW)?,
            to_device: ipc.subscriber(&topic::SIM_CAN_TO_DEVICE)?,
            to_host: ipc.subscriber(&topic::SIM_CAN_TO_HOST)?,
        })
    }
}

/// `tandem-recorder --out FILE.mcap [--config FILE]`.
pub struct Recorder {
    out: String,
    ports: Ports,
    /// Taken at stop (closing it ends the writer's queue).
    intake: Option<Intake>,
    writer: Option<JoinHandle<Result<Writer, String>>>,
}

impl Service for Recorder {
    const NAME: &'static str = "recorder";
    const ID: ServiceId = ServiceId::Recorder;
    const OPTIONS: &'static [&'static str] = &["--out"];
    /// SCHED_OTHER on a CPU no realtime service uses ([`recorder_cpus`]).
    const REALTIME: bool = false;

    fn create(shell: &Shell, options: &ExtraArgs) -> Result<Self, String> {
        let e = |e: String| format!("tandem-recorder: {e}");
        let out = options.get("--out").ok_or_else(|| {
            e("--out FILE is required (the MCAP file to write); usage: tandem-recorder --out FILE [--config FILE]".into())
        })?;
        // SAFETY: sysconf with a constant name.
        let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
        let cpus = recorder_cpus(&shell.config, online);
        eprintln!("{}", apply_off_realtime(cpus.as_deref()));
        let ports = Ports::open(&shell.ipc).map_err(|err| e(err.to_string()))?;
        let file = std::fs::OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(out)
            .map_err(|err| e(format!("cannot create {out}: {err}; give a new file name")))?;
        let meta = BTreeMap::from([
            ("source".to_string(), "recorder".to_string()),
            (
                "body_mass_kg".to_string(),
                shell.config.patient.body_mass_kg.to_string(),
            ),
            ("clock".to_string(), "CLOCK_MONOTONIC".to_string()),
        ]);
        let writer = McapWriter::new(BufWriter::new(file), PIPELINE_CHANNELS, &meta).map_err(e)?;
        let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE_SAMPLES);
        let writer = std::thread::Builder::new()
            .name("recorder-writer".into())
            .spawn(move || {
                write_queued(
                    rx,
                    writer,
                    Duration::from_nanos(FLUSH_PERIOD_NS),
                    monotonic_ns,
                )
            })
            .map_err(|err| e(format!("cannot start the writer thread: {err}")))?;
        eprintln!(
            "recorder: recording {} topics into {out}",
            PIPELINE_CHANNELS.len()
        );
        Ok(Recorder {
            out: out.to_string(),
            ports,
            intake: Some(Intake::new(tx)),
            writer: Some(writer),
        })
    }

    fn wait(&mut self) {
        std::thread::sleep(POLL);
    }

    /// Every sample now on every topic, offered to the writer's queue.
    fn step(&mut self, now_ns: u64, _latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let (Some(intake), p) = (self.intake.as_mut(), &self.ports) else {
            return None;
        };
        macro_rules! drain {
            ($sub:expr, $variant:ident) => {
                while let Some(x) = $sub.next() {
                    intake.offer(Sample::$variant(x), now_ns);
                }
            };
        }
        drain!(p.state, State);
        drain!(p.teacher, Teacher);
        drain!(p.reference, Reference);
        drain!(p.torque, Torque);
        drain!(p.command, Command);
        drain!(p.operator, Operator);
        drain!(p.status, Status);
        drain!(p.imu, Imu);
        drain!(p.to_device, CanToDevice);
        drain!(p.to_host, CanToHost);
        Some(ServiceState::Active)
    }

    /// `samples`: taken off the topics; `rejected_inputs`: dropped because
    /// the writer's queue was full.
    fn fill_status(&self, s: &mut Status) {
        if let Some(intake) = &self.intake {
            s.samples = intake.counts.iter().map(|c| c.received).sum();
            s.rejected_inputs = intake.counts.iter().map(|c| c.dropped).sum();
            s.faults = if intake.writer_gone {
                fault::DEVICE_FAULT
            } else {
                0
            };
        }
    }

    /// The writer thread ended: nothing more can be written.
    fn done(&self) -> bool {
        self.intake.as_ref().is_some_and(|i| i.writer_gone)
    }

    fn stop(&mut self, _shell: &mut Shell) -> Result<(), String> {
        let out = &self.out;
        let (Some(intake), Some(writer)) = (self.intake.take(), self.writer.take()) else {
            return Ok(());
        };
        let counts = intake.close();
        let e = |e: String| format!("tandem-recorder: {e}");
        let mut writer = writer
            .join()
            .map_err(|_| e(format!("the writer thread of {out} panicked; recover the file with `tandem record recover {out} OUT.mcap`")))?
            .map_err(|err| e(format!("writing {out} failed: {err}; recover what was written with `tandem record recover {out} OUT.mcap`")))?;
        writer
            .write_metadata(
                "recorder",
                &counts_metadata(&counts, &writer.written.clone()),
            )
            .map_err(e)?;
        let inner = writer.finish().map_err(e)?;
        inner
            .into_inner()
            .map_err(|err| e(format!("cannot flush {out}: {err}")))?
            .sync_all()
            .map_err(|err| e(format!("cannot sync {out}: {err}")))?;
        eprintln!("recorder: {out} complete: {}", counts_summary(&counts));
        Ok(())
    }
}
