//! The recorder child of `tandem run --record FILE`: started before the
//! services, polled by the watch loop, stopped last so the recording holds
//! every service's safe stop.
use std::path::PathBuf;

/// How long the recorder may take to drain its queue and write the summary
/// after SIGTERM before it is killed (the file is then recoverable).
pub const RECORDER_STOP_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(10);

/// Starts a process beside the chain (`bin args [--config config]`) in its
/// own process group (Ctrl-C reaches only the supervisor), stopped by
/// SIGTERM if its parent dies.
pub fn spawn_aux(
    bin: &std::path::Path,
    args: &[&std::ffi::OsStr],
    config: Option<&std::path::Path>,
) -> Result<std::process::Child, String> {
    use std::os::unix::process::CommandExt;
    let mut cmd = std::process::Command::new(bin);
    cmd.args(args);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    cmd.process_group(0);
    // SAFETY: prctl is async-signal-safe.
    unsafe {
        cmd.pre_exec(|| {
            libc::prctl(libc::PR_SET_PDEATHSIG, libc::SIGTERM);
            Ok(())
        });
    }
    cmd.spawn()
        .map_err(|e| format!("cannot start {}: {e}", bin.display()))
}

/// SIGTERM to `child`, then up to `timeout` for it to exit (then SIGKILL):
/// how it ended, or None when it had to be killed.
pub fn stop_aux(
    child: &mut std::process::Child,
    timeout: std::time::Duration,
) -> Option<std::process::ExitStatus> {
    // SAFETY: signalling our own child by its pid.
    unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    let until = std::time::Instant::now() + timeout;
    loop {
        match child.try_wait() {
            Ok(Some(st)) => return Some(st),
            Ok(None) if std::time::Instant::now() < until => {
                std::thread::sleep(std::time::Duration::from_millis(10))
            }
            _ => {
                let _ = child.kill();
                let _ = child.wait();
                return None;
            }
        }
    }
}

/// The recorder started by `tandem run --record FILE`. Supervised, but not
/// part of the control chain: its death is reported, never answered with
/// a safe stop, and it is not restarted (a new process would need a new
/// file; the old one is recoverable).
pub struct RecorderChild {
    child: Option<std::process::Child>,
    file: PathBuf,
}

impl RecorderChild {
    /// Refuses an existing file or a missing binary before anything starts.
    pub fn check(bin_dir: &std::path::Path, file: &std::path::Path) -> Result<PathBuf, String> {
        if file.exists() {
            return Err(format!(
                "--record {}: the file exists; give a new file name (a recording is never overwritten)",
                file.display()
            ));
        }
        let bin = bin_dir.join("tandem-recorder");
        if !bin.exists() {
            return Err(format!(
                "{} not found; build it with `cargo build --workspace --bins`",
                bin.display()
            ));
        }
        Ok(bin)
    }

    /// Starts `bin --out file`, in its own process group (Ctrl-C reaches
    /// only the supervisor), stopped by SIGTERM if the supervisor dies.
    pub fn start(
        bin: &std::path::Path,
        config: Option<&std::path::Path>,
        file: &std::path::Path,
    ) -> Result<(RecorderChild, String), String> {
        let out = [std::ffi::OsStr::new("--out"), file.as_os_str()];
        let child = spawn_aux(bin, &out, config)?;
        let msg = format!(
            "started recorder (pid {}) into {}",
            child.id(),
            file.display()
        );
        Ok((
            RecorderChild {
                child: Some(child),
                file: file.to_path_buf(),
            },
            msg,
        ))
    }

    /// A line when the recorder has died since the last call.
    pub fn poll(&mut self) -> Option<String> {
        let st = self.child.as_mut()?.try_wait().ok()??;
        self.child = None;
        Some(format!(
            "recorder died ({}); the pipeline runs on (not a safety event); save what it wrote with `tandem record recover {} OUT.mcap`",
            crate::run::describe_exit(&st),
            self.file.display()
        ))
    }

    /// SIGTERM, then waits for the summary; a line saying how it ended and
    /// whether the file is complete.
    pub fn stop(mut self) -> String {
        let Some(mut child) = self.child.take() else {
            return format!(
                "the recording {} is incomplete (the recorder died); recover it with `tandem record recover`",
                self.file.display()
            );
        };
        match stop_aux(&mut child, RECORDER_STOP_TIMEOUT) {
            Some(st) if st.success() => {
                format!("recorder stopped; {} is complete", self.file.display())
            }
            Some(st) => format!(
                "recorder stopped ({}); if {} is incomplete, `tandem record recover` saves it",
                crate::run::describe_exit(&st),
                self.file.display()
            ),
            None => format!(
                "recorder did not finish within {} s of SIGTERM: killed; recover {} with `tandem record recover`",
                RECORDER_STOP_TIMEOUT.as_secs(),
                self.file.display()
            ),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_existing_recording_or_a_missing_recorder_is_refused_before_anything_starts() {
        let dir = std::env::temp_dir().join(format!("tandem-rec-check-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let file = dir.join("old.mcap");
        std::fs::write(&file, b"x").unwrap();
        let e = RecorderChild::check(&dir, &file).unwrap_err();
        assert!(e.contains("exists") && e.contains("new file name"), "{e}");
        let e = RecorderChild::check(&dir, &dir.join("new.mcap")).unwrap_err();
        assert!(
            e.contains("tandem-recorder") && e.contains("cargo build"),
            "{e}"
        );
        std::fs::write(dir.join("tandem-recorder"), b"").unwrap();
        assert_eq!(
            RecorderChild::check(&dir, &dir.join("new.mcap")).unwrap(),
            dir.join("tandem-recorder")
        );
        let _ = std::fs::remove_dir_all(&dir);
    }
}
