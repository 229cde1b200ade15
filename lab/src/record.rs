//! `tandem record recover IN.mcap OUT.mcap`: a recording cut short (the
//! recorder or the machine died before the summary) rewritten as a valid
//! file with a summary, every complete chunk kept.
use std::io::BufWriter;
use std::path::PathBuf;

use clap::Subcommand;

#[derive(Subcommand)]
pub enum RecordCommand {
    /// Rewrites a cut-short recording (e.g. after kill -9) as a valid MCAP file with a summary.
    Recover {
        /// The damaged recording.
        input: PathBuf,
        /// The file to write (must not exist).
        output: PathBuf,
    },
}

pub fn run(c: &RecordCommand) -> Result<(), String> {
    match c {
        RecordCommand::Recover { input, output } => {
            let bytes = std::fs::read(input)
                .map_err(|e| format!("cannot read {}: {e}", input.display()))?;
            let file = std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(output)
                .map_err(|e| {
                    format!(
                        "cannot create {}: {e}; give a new file name",
                        output.display()
                    )
                })?;
            let (w, r) = tandem_record::recover(&bytes, BufWriter::new(file))
                .map_err(|e| format!("{}: {e}", input.display()))?;
            w.into_inner()
                .map_err(|e| format!("cannot write {}: {e}", output.display()))?;
            println!(
                "{}: saved {} messages on {} channels into {} ({})",
                input.display(),
                r.messages,
                r.channels,
                output.display(),
                r.stopped
                    .map(|s| format!("reading stopped: {s}"))
                    .unwrap_or_else(|| "the input was complete".into())
            );
            if r.messages == 0 {
                return Err(format!(
                    "{}: no complete message to save (the file ends before its first chunk)",
                    input.display()
                ));
            }
            Ok(())
        }
    }
}
