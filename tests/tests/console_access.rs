//! Who may reach the console: on loopback anyone on the host; on any other
//! address the console refuses to start without a token and TLS, in one
//! line naming the fix; with both, the page is HTTPS and its API answers
//! only to the token. Judged from outside on the real binary.
use std::process::Command;
use std::time::{Duration, Instant};

use tandem_e2e::Fixture;
use tandem_e2e::console::{Ports, free_port, write_config};

#[test]
fn a_non_loopback_bind_without_token_or_tls_refuses_to_start_in_one_line() {
    let fx = Fixture::new("con-bind");
    let port = free_port();
    let config = write_config(
        fx.dir(),
        Ports {
            page: port,
            foxglove: 0,
        },
        &[("bind", &format!("bind = \"0.0.0.0:{port}\""))],
    );
    let out = fx.output(fx.bin("tandem-console").args(["--config", &config]));
    assert!(
        !out.status.success(),
        "it started on 0.0.0.0 without a token"
    );
    let err = String::from_utf8_lossy(&out.stderr);
    let line = err
        .lines()
        .find(|l| l.contains("refusing"))
        .unwrap_or_else(|| panic!("no refusal line:\n{err}"));
    assert!(
        line.contains("0.0.0.0")
            && line.contains("token")
            && line.contains("TLS")
            && line.contains("bind 127.0.0.1"),
        "the line names the problem and the fix: {line}"
    );
}

#[test]
fn with_a_token_and_a_certificate_the_page_is_https_and_the_api_needs_the_token() {
    let fx = Fixture::new("con-tls");
    let dir = fx.dir();
    let (cert, key) = (dir.join("cert.pem"), dir.join("key.pem"));
    let made = Command::new("openssl")
        .args([
            "req",
            "-x509",
            "-newkey",
            "ec",
            "-pkeyopt",
            "ec_paramgen_curve:prime256v1",
            "-nodes",
            "-days",
            "1",
            "-subj",
            "/CN=127.0.0.1",
            "-addext",
            "subjectAltName=IP:127.0.0.1",
        ])
        .arg("-keyout")
        .arg(&key)
        .arg("-out")
        .arg(&cert)
        .output()
        .expect("openssl runs");
    assert!(
        made.status.success(),
        "{}",
        String::from_utf8_lossy(&made.stderr)
    );
    let port = free_port();
    let config = write_config(
        dir,
        Ports {
            page: port,
            foxglove: 0,
        },
        &[
            ("bind", &format!("bind = \"0.0.0.0:{port}\"")),
            ("token", "token = \"test-token-1\""),
            ("tls_cert", &format!("tls_cert = \"{}\"", cert.display())),
            ("tls_key", &format!("tls_key = \"{}\"", key.display())),
        ],
    );
    let console = fx.start("tandem-console", &["--config", &config]);
    let curl = |path: &str, token: Option<&str>| -> (String, String) {
        let mut c = Command::new("curl");
        c.args([
            "-s",
            "-o",
            "-",
            "-w",
            "\n%{http_code}",
            "--max-time",
            "5",
            "--cacert",
        ])
        .arg(&cert);
        if let Some(t) = token {
            c.args(["-H", &format!("Authorization: Bearer {t}")]);
        }
        let out = c
            .arg(format!("https://127.0.0.1:{port}{path}"))
            .output()
            .expect("curl runs");
        let text = String::from_utf8_lossy(&out.stdout).into_owned();
        let (body, code) = text.rsplit_once('\n').unwrap_or(("", &text));
        (code.to_string(), body.to_string())
    };
    let until = Instant::now() + Duration::from_secs(20);
    while curl("/", None).0 != "200" {
        assert!(
            Instant::now() < until,
            "the console never answered over TLS:\n{}",
            console.output()
        );
        assert!(
            console.try_wait().is_none(),
            "the console exited:\n{}",
            console.output()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let (code, body) = curl("/api/config", None);
    assert_eq!(code, "401", "{body}");
    assert!(body.contains("token"), "{body}");
    assert_eq!(curl("/api/config", Some("wrong")).0, "401");
    let (code, body) = curl("/api/config", Some("test-token-1"));
    assert_eq!(code, "200", "{body}");
    assert!(body.contains("\"auth\":true"), "{body}");
    // Plain HTTP on the TLS port is not served.
    let plain = Command::new("curl")
        .args([
            "-s",
            "-o",
            "/dev/null",
            "-w",
            "%{http_code}",
            "--max-time",
            "3",
        ])
        .arg(format!("http://127.0.0.1:{port}/api/config"))
        .output()
        .unwrap();
    assert_ne!(String::from_utf8_lossy(&plain.stdout), "200");
    console.stop_cleanly(Duration::from_secs(10));
}
