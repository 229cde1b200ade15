//! tandem-imu-ingest: wait on the IMU source, orientations → calibrated
//! teacher angles, publish `teacher_angles` (architecture row "imu-ingest").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

use std::process::ExitCode;
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_contract::sample::TeacherAngles;
use tandem_imu_ingest::{ImuSource, Ingest, open_source};
use tandem_ipc::Pub;
use tandem_rt::clock::monotonic_ns;
use tandem_service::Shell;

/// Wake at least this often when the suit is silent, so status keeps flowing.
const IDLE_WAIT: Duration = Duration::from_millis(50);

/// What the loop runs on: shell, source, output, step.
type Running = (Shell, Box<dyn ImuSource>, Pub<TeacherAngles>, Ingest);

fn start() -> Result<Running, String> {
    let shell = Shell::start("imu-ingest", ServiceId::ImuIngest)?;
    let source = open_source(&shell.ipc, &shell.config).map_err(|e| format!("imu-ingest: {e}"))?;
    let out = shell
        .ipc
        .publisher::<TeacherAngles>(&tandem_contract::topic::TEACHER_ANGLES)
        .map_err(|e| format!("imu-ingest: {e}"))?;
    let imu = &shell.config.imu;
    let ingest = Ingest::new(
        imu.calibration_samples as usize,
        imu.calibration_max_spread_deg.to_radians(),
    );
    Ok((shell, source, out, ingest))
}

fn main() -> ExitCode {
    let (mut shell, mut source, out, mut ingest) = match start() {
        Ok(s) => s,
        Err(e) => {
            eprintln!("{e}");
            return ExitCode::FAILURE;
        }
    };
    while !shell.stopping() {
        source.wait(monotonic_ns(), IDLE_WAIT);
        let latency = &mut shell.stage_latency;
        let (n, refused) = ingest.run_once(source.as_mut(), &out, monotonic_ns, |ns| {
            latency.record_ns(ns)
        });
        if let Some(e) = refused {
            // Once, during the start-up calibration.
            eprintln!("imu-ingest: standing calibration refused, running uncalibrated: {e}");
        }
        let now = monotonic_ns();
        shell.poll_commands(|_| {});
        ingest.fill_status(shell.status_mut());
        if n > 0 {
            shell.set_state(ServiceState::Active, now);
        }
        shell.maybe_publish_status(now);
    }
    shell.finish();
    ExitCode::SUCCESS
}
