//! can-io and the simulator on SocketCAN refuse to start on a missing
//! interface with one line naming it and the command that brings it up.
//! (This host has no CAN support; the VM test covers a live vcan.)
//!
//! Needs both binaries: `cargo build --workspace --bins` first.
use tandem_config::EMBEDDED_DEFAULT;
use tandem_e2e::Fixture;

/// The default config with its buses renamed to interfaces that do not exist.
fn config_with_missing_buses(fx: &Fixture) -> std::path::PathBuf {
    let text = EMBEDDED_DEFAULT
        .replacen("name = \"can0\"", "name = \"vcantdm8\"", 1)
        .replacen("name = \"can1\"", "name = \"tdmcan9\"", 1);
    assert!(text.contains("vcantdm8") && text.contains("tdmcan9"));
    let path = fx.dir().join("tandem.toml");
    std::fs::write(&path, text).unwrap();
    path
}

/// Runs `bin args` under a private prefix; its exit success and last stderr line.
fn run(bin: &str, args: &[&str], tag: &str) -> (bool, String) {
    let out = Fixture::new(tag).run(bin, args);
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let last = stderr.lines().last().unwrap_or_default().to_string();
    (out.status.success(), last)
}

#[test]
fn a_missing_interface_is_refused_with_its_name_and_the_fix() {
    let fx = Fixture::new("canio-socketcan");
    let config = config_with_missing_buses(&fx);
    let config = config.to_str().unwrap();
    for bin in ["tandem-can-io", "tandem-sim"] {
        let (ok, line) = run(bin, &["--config", config, "--bus", "socketcan"], bin);
        assert!(!ok, "{bin} must refuse to start");
        assert!(line.contains("vcantdm8"), "{bin}: {line}");
        assert!(
            line.contains("ip link add dev vcantdm8 type vcan; ip link set vcantdm8 up"),
            "{bin}: {line}"
        );
    }
}

#[test]
fn bad_bus_and_motor_options_are_one_line_with_the_choices() {
    let (ok, line) = run("tandem-can-io", &["--bus", "serial"], "opt1");
    assert!(!ok);
    assert!(
        line.contains("--bus \"serial\"") && line.contains("shm or socketcan"),
        "{line}"
    );
    let (ok, line) = run("tandem-can-io", &["--motors-disabled", "maybe"], "opt2");
    assert!(!ok);
    assert!(line.contains("--motors-disabled true or false"), "{line}");
    let (ok, line) = run("tandem-sim", &["--bus", "serial"], "opt3");
    assert!(!ok);
    assert!(line.contains("shm or socketcan"), "{line}");
}
