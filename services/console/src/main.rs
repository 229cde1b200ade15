//! `tandem-console [--config FILE] [--sim true]`: the operator console
//! until SIGINT/SIGTERM (docs/console.md). `tandem run --sim` starts it.
fn main() -> std::process::ExitCode {
    tandem_service::serve::<tandem_console::Console>()
}
