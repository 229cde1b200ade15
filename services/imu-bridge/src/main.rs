//! `tandem-imu-bridge [--config FILE]`: the suit's datagrams from
//! `[imu.udp] address` onto `tandem/imu_raw` until SIGINT/SIGTERM.
//! `tandem run` starts it when `imu.source = "udp"`.
fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_imu_bridge::Bridge>()
}
