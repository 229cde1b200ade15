//! `tandem-recorder --out FILE.mcap [--config FILE]`: records every topic
//! until SIGINT/SIGTERM, then writes the drop counts and the summary.
//! `tandem run --sim --record FILE` starts it; see the crate docs for why it
//! cannot stall the pipeline.
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::collections::BTreeMap;
use std::io::BufWriter;
use std::process::ExitCode;
use std::time::Duration;

use tandem_config::Config;
use tandem_contract::sample::{
    CanBatch, DriveCommand, ImuSample, InteractionTorque, JointState, OperatorCommand, Reference,
    Status, TeacherAngles,
};
use tandem_contract::topic;
use tandem_ipc::Ipc;
use tandem_record::McapWriter;
use tandem_record::pipeline::{PIPELINE_CHANNELS, Sample};
use tandem_recorder::{
    FLUSH_PERIOD_NS, Intake, QUEUE_SAMPLES, apply_off_realtime, counts_metadata, counts_summary,
    recorder_cpus, write_queued,
};
use tandem_rt::clock::monotonic_ns;

/// How long the intake sleeps between polls of the topics: short against
/// the smallest queue (4 samples of the 200 Hz teacher = 20 ms).
const POLL: Duration = Duration::from_millis(1);

fn main() -> ExitCode {
    tandem_service::exit(run().map_err(|e| format!("tandem-recorder: {e}")))
}

fn run() -> Result<(), String> {
    tandem_service::install_signal_handlers();
    let (config_path, extra) =
        tandem_service::parse_args("tandem-recorder", std::env::args().skip(1), &["--out"])?;
    let out = extra.get("--out").ok_or(
        "--out FILE is required (the MCAP file to write); usage: tandem-recorder --out FILE [--config FILE]",
    )?;
    let config = match &config_path {
        Some(p) => Config::load(std::path::Path::new(p)).map_err(|e| e.to_string())?,
        None => Config::embedded(),
    };
    // SAFETY: sysconf with a constant name.
    let online = unsafe { libc::sysconf(libc::_SC_NPROCESSORS_ONLN) }.max(1) as usize;
    let cpus = recorder_cpus(&config, online);
    eprintln!("{}", apply_off_realtime(cpus.as_deref()));

    let ipc = Ipc::new("recorder").map_err(|e| e.to_string())?;
    let e = |e: tandem_ipc::IpcError| e.to_string();
    let state = ipc
        .subscriber::<JointState>(&topic::JOINT_STATE)
        .map_err(e)?;
    let teacher = ipc
        .subscriber::<TeacherAngles>(&topic::TEACHER_ANGLES)
        .map_err(e)?;
    let reference = ipc.subscriber::<Reference>(&topic::REFERENCE).map_err(e)?;
    let torque = ipc
        .subscriber::<InteractionTorque>(&topic::INTERACTION_TORQUE)
        .map_err(e)?;
    let command = ipc
        .subscriber::<DriveCommand>(&topic::DRIVE_COMMAND)
        .map_err(e)?;
    let operator = ipc
        .subscriber::<OperatorCommand>(&topic::OPERATOR_COMMAND)
        .map_err(e)?;
    let status = ipc.subscriber::<Status>(&topic::STATUS).map_err(e)?;
    let imu = ipc.subscriber::<ImuSample>(&topic::IMU_RAW).map_err(e)?;
    let to_device = ipc
        .subscriber::<CanBatch>(&topic::SIM_CAN_TO_DEVICE)
        .map_err(e)?;
    let to_host = ipc
        .subscriber::<CanBatch>(&topic::SIM_CAN_TO_HOST)
        .map_err(e)?;

    let file = std::fs::OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(out)
        .map_err(|e| format!("cannot create {out}: {e}; give a new file name"))?;
    let meta = BTreeMap::from([
        ("source".to_string(), "recorder".to_string()),
        (
            "body_mass_kg".to_string(),
            config.patient.body_mass_kg.to_string(),
        ),
        ("clock".to_string(), "CLOCK_MONOTONIC".to_string()),
    ]);
    let writer = McapWriter::new(BufWriter::new(file), PIPELINE_CHANNELS, &meta)?;
    let (tx, rx) = std::sync::mpsc::sync_channel(QUEUE_SAMPLES);
    let thread = std::thread::Builder::new()
        .name("recorder-writer".into())
        .spawn(move || {
            write_queued(
                rx,
                writer,
                Duration::from_nanos(FLUSH_PERIOD_NS),
                monotonic_ns,
            )
        })
        .map_err(|e| format!("cannot start the writer thread: {e}"))?;
    eprintln!(
        "recorder: recording {} topics into {out}",
        PIPELINE_CHANNELS.len()
    );

    let mut intake = Intake::new(tx);
    while !tandem_service::stop_requested() && !intake.writer_gone {
        let now = monotonic_ns();
        macro_rules! drain {
            ($sub:expr, $variant:ident) => {
                while let Some(x) = $sub.next() {
                    intake.offer(Sample::$variant(x), now);
                }
            };
        }
        drain!(state, State);
        drain!(teacher, Teacher);
        drain!(reference, Reference);
        drain!(torque, Torque);
        drain!(command, Command);
        drain!(operator, Operator);
        drain!(status, Status);
        drain!(imu, Imu);
        drain!(to_device, CanToDevice);
        drain!(to_host, CanToHost);
        std::thread::sleep(POLL);
    }
    let counts = intake.close();
    let mut writer = thread
        .join()
        .map_err(|_| format!("the writer thread of {out} panicked; recover the file with `tandem record recover {out} OUT.mcap`"))?
        .map_err(|e| format!("writing {out} failed: {e}; recover what was written with `tandem record recover {out} OUT.mcap`"))?;
    writer.write_metadata(
        "recorder",
        &counts_metadata(&counts, &writer.written.clone()),
    )?;
    let inner = writer.finish()?;
    inner
        .into_inner()
        .map_err(|e| format!("cannot flush {out}: {e}"))?
        .sync_all()
        .map_err(|e| format!("cannot sync {out}: {e}"))?;
    eprintln!("recorder: {out} complete: {}", counts_summary(&counts));
    Ok(())
}
