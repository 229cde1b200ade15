//! The console child of `tandem run` (`tandem-console`, docs/console.md):
//! on by default with `--sim`, opt-in on the real buses (`--console`).
//! Like the recorder it sits beside the chain: started after the services,
//! its death reported and never answered with a safe stop, not restarted.
use std::path::{Path, PathBuf};
use std::time::Duration;

use crate::recorder::{spawn_aux, stop_aux};

/// `TANDEM_CONSOLE=off` keeps `tandem run --sim` from starting the console
/// (scripts and tests that run many pipelines at once).
pub const CONSOLE_ENV: &str = "TANDEM_CONSOLE";
/// How long the console may take to close its connections after SIGTERM.
pub const CONSOLE_STOP_TIMEOUT: Duration = Duration::from_secs(5);

/// Whether a run starts the console: `--no-console` never, `--console`
/// always, else with `--sim` unless [`CONSOLE_ENV`] is `off`.
pub fn wanted(sim: bool, console: bool, no_console: bool, env: Option<&str>) -> bool {
    !no_console && (console || (sim && env != Some("off")))
}

pub struct ConsoleChild {
    child: Option<std::process::Child>,
}

impl ConsoleChild {
    /// The console's binary in `bin_dir`, or why it cannot start.
    pub fn check(bin_dir: &Path) -> Result<PathBuf, String> {
        let bin = bin_dir.join("tandem-console");
        if bin.exists() {
            Ok(bin)
        } else {
            Err(format!(
                "{} not found; build it with `cargo build --workspace --bins`, or run with --no-console",
                bin.display()
            ))
        }
    }

    /// Starts `bin [--sim true] [--config config]`.
    pub fn start(
        bin: &Path,
        config: Option<&Path>,
        sim: bool,
    ) -> Result<(ConsoleChild, String), String> {
        let args: &[&std::ffi::OsStr] = if sim {
            &[std::ffi::OsStr::new("--sim"), std::ffi::OsStr::new("true")]
        } else {
            &[]
        };
        let child = spawn_aux(bin, args, config)?;
        let msg = format!("started console (pid {})", child.id());
        Ok((ConsoleChild { child: Some(child) }, msg))
    }

    /// A line when the console has died since the last call.
    pub fn poll(&mut self) -> Option<String> {
        let st = self.child.as_mut()?.try_wait().ok()??;
        self.child = None;
        Some(format!(
            "console exited ({}); the pipeline runs on (not a safety event); `tandem status` and `tandem estop` still work from a terminal",
            crate::run::describe_exit(&st)
        ))
    }

    /// SIGTERM, then how it ended.
    pub fn stop(mut self) -> String {
        let Some(mut child) = self.child.take() else {
            return "console had exited".to_string();
        };
        match stop_aux(&mut child, CONSOLE_STOP_TIMEOUT) {
            Some(st) if st.success() => "console stopped".to_string(),
            Some(st) => format!("console stopped ({})", crate::run::describe_exit(&st)),
            None => format!(
                "console did not stop within {} s of SIGTERM: killed",
                CONSOLE_STOP_TIMEOUT.as_secs()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_console_comes_with_the_simulator_unless_turned_off() {
        assert!(wanted(true, false, false, None));
        assert!(!wanted(true, false, false, Some("off")));
        assert!(!wanted(true, true, true, None), "--no-console wins");
        assert!(!wanted(false, false, false, None), "opt-in on real buses");
        assert!(
            wanted(false, true, false, Some("off")),
            "--console is explicit"
        );
    }
}
