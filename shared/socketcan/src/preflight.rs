//! Is a CAN interface there and up? Read from `/sys/class/net/NAME` before
//! anything is started, so that a missing or down bus is refused with the
//! command that fixes it instead of a loop that starts in the safe state.
use std::path::Path;

/// `IFF_UP` in `/sys/class/net/NAME/flags` (linux/if.h).
const IFF_UP: u32 = 0x1;

/// The shell command that creates (for `vcan*`) and brings up interface
/// `name` at `bitrate` bit/s.
pub fn bring_up_command(name: &str, bitrate: u32) -> String {
    if name.starts_with("vcan") {
        format!("ip link add dev {name} type vcan; ip link set {name} up")
    } else {
        format!("ip link set {name} up type can bitrate {bitrate}")
    }
}

/// Why an interface cannot be used, in one line with the fix.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PreflightError {
    /// No such network interface.
    Missing { name: String, fix: String },
    /// The interface exists but is not up.
    Down { name: String, fix: String },
}

impl std::fmt::Display for PreflightError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PreflightError::Missing { name, fix } => write!(
                f,
                "CAN interface {name} does not exist: create or plug it in and bring it up with `{fix}` (as root), or name the right interface in the config's [[can.bus]]"
            ),
            PreflightError::Down { name, fix } => write!(
                f,
                "CAN interface {name} is down: bring it up with `{fix}` (as root)"
            ),
        }
    }
}

impl std::error::Error for PreflightError {}

/// Checks interface `name` under the sysfs network directory `net_dir`
/// (`/sys/class/net` on a real system; tests pass a temporary one).
pub fn check_interface_in(net_dir: &Path, name: &str, bitrate: u32) -> Result<(), PreflightError> {
    let fix = bring_up_command(name, bitrate);
    let dir = net_dir.join(name);
    if !dir.exists() {
        return Err(PreflightError::Missing {
            name: name.into(),
            fix,
        });
    }
    let flags = std::fs::read_to_string(dir.join("flags"))
        .ok()
        .and_then(|s| u32::from_str_radix(s.trim().trim_start_matches("0x"), 16).ok());
    match flags {
        Some(f) if f & IFF_UP != 0 => Ok(()),
        // Unreadable flags count as down: the fix is the same command.
        _ => Err(PreflightError::Down {
            name: name.into(),
            fix,
        }),
    }
}

/// [`check_interface_in`] on `/sys/class/net`.
pub fn check_interface(name: &str, bitrate: u32) -> Result<(), PreflightError> {
    check_interface_in(Path::new("/sys/class/net"), name, bitrate)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn net_dir(tag: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!(
            "tandem-socketcan-preflight-{tag}-{}",
            std::process::id()
        ));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn a_missing_interface_names_itself_and_the_command_that_creates_it() {
        let d = net_dir("missing");
        let e = check_interface_in(&d, "vcan0", 1_000_000).unwrap_err();
        let line = e.to_string();
        assert!(matches!(e, PreflightError::Missing { .. }));
        assert!(line.contains("vcan0 does not exist"), "{line}");
        assert!(
            line.contains("ip link add dev vcan0 type vcan; ip link set vcan0 up"),
            "{line}"
        );
        assert!(!line.contains('\n'));
        let e = check_interface_in(&d, "can1", 500_000).unwrap_err();
        assert!(
            e.to_string()
                .contains("ip link set can1 up type can bitrate 500000"),
            "{e}"
        );
    }

    #[test]
    fn the_up_flag_decides_between_up_and_down() {
        let d = net_dir("flags");
        std::fs::create_dir_all(d.join("can0")).unwrap();
        std::fs::create_dir_all(d.join("can1")).unwrap();
        std::fs::create_dir_all(d.join("can2")).unwrap();
        // NOARP | UP | RUNNING, as the kernel writes it.
        std::fs::write(d.join("can0/flags"), "0x40081\n").unwrap();
        std::fs::write(d.join("can1/flags"), "0x80\n").unwrap();
        assert_eq!(check_interface_in(&d, "can0", 1_000_000), Ok(()));
        let e = check_interface_in(&d, "can1", 1_000_000).unwrap_err();
        assert!(matches!(e, PreflightError::Down { .. }));
        assert!(
            e.to_string().contains(
                "can1 is down: bring it up with `ip link set can1 up type can bitrate 1000000`"
            ),
            "{e}"
        );
        // No flags file: treated as down, never a panic.
        assert!(matches!(
            check_interface_in(&d, "can2", 1_000_000),
            Err(PreflightError::Down { .. })
        ));
    }
}
