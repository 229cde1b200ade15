//! tandem-imu-ingest: wait on the IMU source, orientations → calibrated
//! teacher angles, publish `teacher_angles` (docs/architecture.md, row "imu-ingest").
#[global_allocator]
static ALLOCATOR: tandem_rt::pool::PoolAllocator = tandem_rt::pool::PoolAllocator;

fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_imu_ingest::ImuIngest>()
}
