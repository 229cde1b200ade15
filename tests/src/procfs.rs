//! What /proc says about the processes of one installation: they are found
//! by the prefix in their environment, which every process a fixture starts
//! carries and passes on to what it starts in turn.
use std::path::Path;

/// Pids of the live processes (not this one) whose `TANDEM_IPC_PREFIX` is
/// `prefix` (`exact`) or starts with it (prefixes made from it, such as the
/// audit's). A zombie has no environment left and is not listed.
pub fn marked(prefix: &str, exact: bool) -> Vec<i32> {
    let me = std::process::id() as i32;
    let marker = format!("{}={prefix}", tandem_ipc::PREFIX_ENV).into_bytes();
    let Ok(dir) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    dir.flatten()
        .filter_map(|e| e.file_name().to_string_lossy().parse::<i32>().ok())
        .filter(|&pid| pid != me && has_marker(pid, &marker, exact))
        .collect()
}

fn has_marker(pid: i32, marker: &[u8], exact: bool) -> bool {
    std::fs::read(format!("/proc/{pid}/environ")).is_ok_and(|env| {
        env.split(|&b| b == 0).any(|kv| {
            if exact {
                kv == marker
            } else {
                kv.starts_with(marker)
            }
        })
    })
}

/// The file name of the executable process `pid` runs.
pub fn exe_name(pid: i32) -> Option<String> {
    let exe = std::fs::read_link(format!("/proc/{pid}/exe")).ok()?;
    Some(Path::new(&exe).file_name()?.to_string_lossy().into_owned())
}

/// The command line of `pid`, arguments separated by spaces.
pub fn cmdline(pid: i32) -> String {
    std::fs::read(format!("/proc/{pid}/cmdline"))
        .map(|raw| {
            raw.split(|&b| b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect::<Vec<_>>()
                .join(" ")
        })
        .unwrap_or_default()
}
