//! The operator console's page in a real browser: `tandem run --sim` with
//! its console on a free loopback port, and tests/console_browser.py driving
//! headless Chromium (Debian's `chromium` and `chromium-driver`, through
//! Selenium) against the page: the plots update, an impedance set for RH
//! alone is confirmed in green, k_low -5 is refused in red by name, the
//! e-stop brings can-io to `safe` on the page and in /api/status, and resume
//! brings it back. Judged from outside as well: `tandem status` (the CLI,
//! not the console) shows RH's k_low 123 after the apply with the other
//! joints unchanged and can-io out of its safe state after the resume, and
//! the run logged the page's e-stop and resume. The e-stop's click-to-safe
//! time is reported, not judged. The screenshots are kept in
//! target/test-artifacts/console/.
//!
//! Without the browser, its driver or the `selenium` package the test says
//! so and passes, unless TANDEM_REQUIRE_BROWSER is set (scripts/test-all.sh
//! sets it; scripts/setup.sh installs them).
use std::io::{Read, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use serde_json::Value;
use tandem_e2e::Fixture;

const CHROMIUM: &str = "/usr/bin/chromium";
const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const UP: Duration = Duration::from_secs(60);
/// The script's own waits are bounded; this only stops a wedged browser.
const SCRIPT: Duration = Duration::from_secs(180);
/// What the script sets (tests/console_browser.py: JOINT, K_LOW).
const JOINT: &str = "RH";
const K_LOW: f64 = 123.0;
const SCREENSHOTS: [&str; 7] = [
    "1-loaded.png",
    "2-applied.png",
    "3-refused.png",
    "4-estop.png",
    "5-resumed.png",
    "plots-a.png",
    "plots-b.png",
];

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ sits in the workspace")
        .to_path_buf()
}

/// The interpreter that has `selenium`, when the browser and its driver
/// are installed too; None (the test is skipped) otherwise.
fn browser_python() -> Option<String> {
    let python = std::env::var("TANDEM_PYTHON").unwrap_or_else(|_| "python3".into());
    let has_selenium = Command::new(&python)
        .args(["-c", "import selenium"])
        .output()
        .is_ok_and(|o| o.status.success());
    let missing: Vec<String> = [CHROMIUM, CHROMEDRIVER]
        .into_iter()
        .filter(|p| !Path::new(p).exists())
        .map(String::from)
        .chain((!has_selenium).then(|| format!("the Python package selenium (for {python})")))
        .collect();
    if missing.is_empty() {
        return Some(python);
    }
    let msg = format!(
        "the browser test needs {}: run scripts/setup.sh (apt-get install chromium chromium-driver; pip install selenium)",
        missing.join(", ")
    );
    assert!(
        std::env::var_os("TANDEM_REQUIRE_BROWSER").is_none(),
        "{msg} (TANDEM_REQUIRE_BROWSER is set)"
    );
    eprintln!("skipped: {msg}");
    None
}

/// A loopback port nobody listens on now.
fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .expect("a free loopback port")
        .port()
}

/// GET `path` from the console: its status code and body, or None when it
/// does not answer.
fn get(port: u16, path: &str) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    write!(
        s,
        "GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n\r\n"
    )
    .ok()?;
    let mut raw = Vec::new();
    s.read_to_end(&mut raw).ok()?;
    let text = String::from_utf8_lossy(&raw);
    let (head, body) = text.split_once("\r\n\r\n")?;
    let code = head.split_whitespace().nth(1)?.parse().ok()?;
    Some((code, body.to_string()))
}

/// `tandem status` (the CLI) under the run's config.
fn tandem_status(fx: &Fixture, config: &str) -> String {
    let o = fx.run("tandem", &["--config", config, "status"]);
    let out = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "tandem status failed:\n{out}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    out
}

/// The joints' entries of impedance's detail line, e.g. `RH 100/50 Nm/rad 1.00 Hz`.
fn impedance_entries(status: &str) -> Vec<String> {
    let line = status
        .lines()
        .find(|l| l.starts_with("impedance: "))
        .unwrap_or_else(|| panic!("no impedance detail line in tandem status:\n{status}"));
    let (_, joints) = line
        .split_once("f_cut: ")
        .unwrap_or_else(|| panic!("impedance's detail line names no joint: {line}"));
    joints.split(", ").map(str::to_string).collect()
}

/// can-io's state in `tandem status`'s table.
fn canio_state(status: &str) -> String {
    status
        .lines()
        .find_map(|l| {
            let mut w = l.split_whitespace();
            (w.next() == Some("can-io")).then(|| w.next().unwrap_or("").to_string())
        })
        .unwrap_or_else(|| panic!("no can-io row in tandem status:\n{status}"))
}

#[test]
fn the_console_page_plots_sets_impedance_refuses_bad_values_and_estops_in_a_browser() {
    let Some(python) = browser_python() else {
        return;
    };
    let fx = Fixture::with_deadline("console-page", Duration::from_secs(300));
    let port = free_port();
    let config = fx.dir().join("console.toml");
    let text = include_str!("../../deploy/config/tandem.toml")
        .replacen(
            "bind = \"127.0.0.1:8080\"",
            &format!("bind = \"127.0.0.1:{port}\""),
            1,
        )
        .replacen(
            "foxglove_bind = \"127.0.0.1:8765\"",
            "foxglove_bind = \"\"",
            1,
        );
    assert!(
        text.contains(&format!("bind = \"127.0.0.1:{port}\""))
            && text.contains("foxglove_bind = \"\""),
        "deploy/config/tandem.toml no longer has the [console] lines this test rewrites"
    );
    std::fs::write(&config, text).unwrap();
    let config = config.to_str().unwrap().to_string();
    let out = workspace().join("target/test-artifacts/console");
    let _ = std::fs::remove_dir_all(&out);
    std::fs::create_dir_all(&out)
        .unwrap_or_else(|e| panic!("cannot create {}: {e}", out.display()));

    fx.set_env("TANDEM_CONSOLE", "on");
    let run = fx.start("tandem", &["--config", &config, "run", "--sim"]);

    // The page answers, and the run's own requests (the configured mode and
    // profile) are through: the impedance set below is not overwritten.
    let until = Instant::now() + UP;
    let mut last = String::from("no answer");
    let status: Value = loop {
        assert!(
            Instant::now() < until,
            "the console never became ready on port {port} ({last}):\n{}",
            run.output()
        );
        assert!(
            run.try_wait().is_none(),
            "tandem run exited:\n{}",
            run.output()
        );
        std::thread::sleep(Duration::from_millis(200));
        match get(port, "/") {
            Some((200, page)) if page.contains("id=\"estop\"") => {}
            Some((code, _)) => {
                last = format!("GET / answered {code}");
                continue;
            }
            None => continue,
        }
        let Some((200, body)) = get(port, "/api/status") else {
            last = "GET /api/status failed".into();
            continue;
        };
        let v: Value = serde_json::from_str(&body).unwrap_or_else(|e| {
            let end: String = body
                .chars()
                .skip(body.chars().count().saturating_sub(120))
                .collect();
            panic!("the console's /api/status is not JSON ({e}); its end: …{end}")
        });
        if v["canio"] == "active" && v["profile"] == "Z_soft" && v["mode_requested"] == "imu" {
            break v;
        }
        last = format!(
            "canio {}, profile {}, mode requested {}",
            v["canio"], v["profile"], v["mode_requested"]
        );
    };
    assert_eq!(status["impedance"].as_array().map(Vec::len), Some(6));

    let before = tandem_status(&fx, &config);
    let entries_before = impedance_entries(&before);
    assert_eq!(entries_before.len(), 6, "{before}");

    let url = format!("http://127.0.0.1:{port}/");
    let script = workspace().join("tests/console_browser.py");
    let browser = fx.spawn(Command::new(&python).arg(&script).arg(&url).arg(&out));
    let st = browser.wait_for(SCRIPT);
    let output = browser.output();
    let Some(st) = st else {
        browser.kill();
        panic!("the browser script did not finish within {SCRIPT:?}:\n{output}");
    };
    assert!(
        st.success(),
        "the browser script failed ({st}):\n{output}\n--- tandem run:\n{}",
        run.output()
    );
    let line = browser
        .stdout()
        .lines()
        .last()
        .unwrap_or_default()
        .to_string();
    let r: Value = serde_json::from_str(&line)
        .unwrap_or_else(|e| panic!("the script's last line is not JSON ({e}):\n{output}"));
    println!("console page: {line}");
    println!(
        "console page: e-stop click to `safe` on the page: {} ms (wall clock {} ms)",
        r["estop_click_to_safe_ms"], r["estop_click_to_safe_wall_ms"]
    );
    assert_eq!(r["plots_changed"], true, "{line}");
    assert!(r["pixels_changed"].as_u64().unwrap_or(0) > 0, "{line}");
    assert_eq!(r["impedance_applied"], true, "{line}");
    assert_eq!(r["refusal_shown"], true, "{line}");
    assert!(
        r["refusal_message"]
            .as_str()
            .is_some_and(|m| m.contains("k_low")),
        "{line}"
    );
    assert_eq!(r["estop_safe"], true, "{line}");
    assert!(
        r["estop_click_to_safe_ms"]
            .as_f64()
            .is_some_and(|ms| ms >= 0.0),
        "{line}"
    );
    assert_eq!(r["resumed"], true, "{line}");
    assert_eq!(r["page_errors"], serde_json::json!([]), "{line}");

    // From outside the console: the CLI's own view of the pipeline.
    let after = tandem_status(&fx, &config);
    let entries_after = impedance_entries(&after);
    let sent = &r["impedance_sent"];
    assert_eq!(sent["joint"], JOINT, "{line}");
    assert_eq!(sent["k_low"].as_f64(), Some(K_LOW), "{line}");
    let (k_high, f_cut) = (
        sent["k_high"].as_f64().expect("k_high sent"),
        sent["f_cut"].as_f64().expect("f_cut sent"),
    );
    let want = format!("{JOINT} {K_LOW:.0}/{k_high:.0} Nm/rad {f_cut:.2} Hz");
    assert_ne!(
        entries_before[0], want,
        "RH had k_low 123 before the page set it"
    );
    assert_eq!(
        entries_after[0], want,
        "tandem status after the apply:\n{after}"
    );
    assert_eq!(
        entries_after[1..],
        entries_before[1..],
        "only {JOINT} was ticked, yet other joints changed:\n{after}"
    );
    let canio = canio_state(&after);
    assert_ne!(
        canio, "safe",
        "can-io stayed safe after the page's resume:\n{after}"
    );

    let log = run.output();
    assert!(
        log.contains("console: e-stop from 127.0.0.1"),
        "the run did not log the page's e-stop:\n{log}"
    );
    assert!(
        log.contains("console: resume from 127.0.0.1"),
        "the run did not log the page's resume:\n{log}"
    );
    for name in SCREENSHOTS {
        let png = std::fs::read(out.join(name))
            .unwrap_or_else(|e| panic!("no screenshot {name} in {}: {e}", out.display()));
        assert!(
            png.starts_with(b"\x89PNG\r\n\x1a\n") && png.len() > 1000,
            "{name} is not a screenshot"
        );
    }
    run.stop_cleanly(Duration::from_secs(30));
}
