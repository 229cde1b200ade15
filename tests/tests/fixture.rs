//! The fixture itself: nothing it started outlives it, whether the test
//! passes or panics, and its watchdog fails a hung test naming it and what
//! it ran. The panicking and the hanging test run in a child test process
//! (this binary, one helper test selected by `HELPER`).
use std::process::{Command, Output};
use std::time::Duration;

use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_e2e::Fixture;

/// Selects a helper test in a child test process; unset, the helpers pass at once.
const HELPER: &str = "TANDEM_E2E_FIXTURE_HELPER";

/// What a fixture left behind: processes with its prefix in their
/// environment, its files in /dev/shm, its directory.
fn leftovers(prefix: &str, dir: &std::path::Path) -> Vec<String> {
    let marker = format!("{}={prefix}", tandem_ipc::PREFIX_ENV);
    let mut left = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<u32>() else {
            continue;
        };
        if pid == std::process::id() {
            continue;
        }
        if let Ok(env) = std::fs::read(e.path().join("environ"))
            && env
                .split(|&b| b == 0)
                .any(|kv| kv.starts_with(marker.as_bytes()))
        {
            left.push(format!("process {pid}"));
        }
    }
    for e in std::fs::read_dir("/dev/shm").unwrap().flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        if name.starts_with(prefix) {
            left.push(format!("/dev/shm/{name}"));
        }
    }
    if dir.exists() {
        left.push(dir.display().to_string());
    }
    left
}

/// Starts `tandem run --sim` and waits until can-io is active: a supervisor
/// with every real service in process groups of their own.
fn start_pipeline(fx: &Fixture) -> tandem_e2e::Proc {
    let run = fx.start("tandem", &["run", "--sim"]);
    let mut obs = fx.observer();
    let active = obs.wait_status(ServiceId::CanIo, Duration::from_secs(20), |s| {
        s.state == ServiceState::Active.code()
    });
    assert!(
        active.is_some(),
        "can-io never became active:\n{}",
        run.output()
    );
    run
}

#[test]
fn nothing_outlives_a_dropped_fixture() {
    let fx = Fixture::new("leftovers");
    let (prefix, dir) = (fx.prefix().to_string(), fx.dir().to_path_buf());
    let run = start_pipeline(&fx);
    let sim = fx.pid_of("tandem-sim").expect("the sim runs");
    assert_ne!(sim, run.pid(), "the sim is the supervisor's child");
    assert!(
        !leftovers(&prefix, &dir).is_empty(),
        "the running pipeline is seen"
    );
    drop(fx);
    let left = leftovers(&prefix, &dir);
    assert!(left.is_empty(), "left behind: {left:?}");
    assert!(run.try_wait().is_some(), "the supervisor was reaped");
}

/// Runs helper test `name` of this binary in a child test process.
fn helper(fx: &Fixture, name: &str) -> Output {
    let mut cmd = Command::new(std::env::current_exe().unwrap());
    cmd.args([name, "--exact", "--nocapture"]).env(HELPER, name);
    fx.output(&mut cmd)
}

/// The helpers print the prefix and directory of their fixture first.
fn helper_fixture(out: &str) -> (String, std::path::PathBuf) {
    let line = out
        .lines()
        .find_map(|l| l.strip_prefix("helper fixture "))
        .unwrap_or_else(|| panic!("the helper names its fixture:\n{out}"));
    let (prefix, dir) = line.split_once(' ').unwrap();
    (prefix.to_string(), dir.into())
}

fn announce(fx: &Fixture) {
    println!("helper fixture {} {}", fx.prefix(), fx.dir().display());
}

#[test]
fn a_panicking_test_leaves_nothing_behind() {
    let fx = Fixture::new("panics");
    let o = helper(&fx, "helper_panics_with_the_pipeline_running");
    let text = String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the helper fails:\n{text}");
    assert!(text.contains("the helper panics here"), "{text}");
    let (prefix, dir) = helper_fixture(&text);
    let left = leftovers(&prefix, &dir);
    assert!(left.is_empty(), "left behind: {left:?}\n{text}");
}

#[test]
fn the_watchdog_fails_a_hung_test_naming_it_and_what_ran() {
    let fx = Fixture::new("watchdog");
    let o = helper(&fx, "helper_hangs_past_its_deadline");
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "the helper fails:\n{stdout}\n{stderr}");
    assert!(
        stderr.contains("test `helper_hangs_past_its_deadline` (fixture `hangs`) is still running 2 s after it started"),
        "{stderr}"
    );
    // The process it started, with its command line and its last words.
    assert!(
        stderr.contains("running: sh -c") && stderr.contains("tandem-sim"),
        "{stderr}"
    );
    assert!(stderr.contains("last lines of its stderr"), "{stderr}");
    assert!(stderr.contains("helper sim says hello"), "{stderr}");
    assert!(stderr.contains("aborting it"), "{stderr}");
    let (prefix, dir) = helper_fixture(&stdout);
    let left = leftovers(&prefix, &dir);
    assert!(left.is_empty(), "left behind: {left:?}\n{stderr}");
}

#[test]
fn helper_panics_with_the_pipeline_running() {
    if std::env::var(HELPER).as_deref() != Ok("helper_panics_with_the_pipeline_running") {
        return;
    }
    let fx = Fixture::new("panicking");
    announce(&fx);
    let _run = start_pipeline(&fx);
    panic!("the helper panics here");
}

#[test]
fn helper_hangs_past_its_deadline() {
    if std::env::var(HELPER).as_deref() != Ok("helper_hangs_past_its_deadline") {
        return;
    }
    let fx = Fixture::with_deadline("hangs", Duration::from_secs(2));
    announce(&fx);
    // A shell that writes to stderr, then runs the sim in its place.
    let _sim = fx.spawn(Command::new("sh").args([
        "-c",
        "echo helper sim says hello >&2; exec \"$0\" --speed 1.1",
        tandem_e2e::bin_path("tandem-sim").to_str().unwrap(),
    ]));
    loop {
        std::thread::sleep(Duration::from_secs(1));
    }
}
