//! What the console's end-to-end tests share: a config with the console on
//! free ports, plain HTTP requests to it, and the run's readiness.
use std::io::{Read, Write};
use std::net::TcpStream;
use std::path::Path;
use std::time::{Duration, Instant};

/// A TCP port free on loopback now (bound, read, released).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free loopback port")
}

/// The ports of a console config.
#[derive(Debug, Clone, Copy)]
pub struct Ports {
    pub page: u16,
    /// 0: no Foxglove stream.
    pub foxglove: u16,
}

/// The shipped config with `[console]` on `ports` (and `extra` lines
/// replacing the keys they name), written to `dir/console.toml`.
pub fn write_config(dir: &Path, ports: Ports, extra: &[(&str, &str)]) -> String {
    let text = std::fs::read_to_string(crate::workspace().join("deploy/config/tandem.toml"))
        .expect("deploy/config/tandem.toml");
    let fox = match ports.foxglove {
        0 => "foxglove_bind = \"\"".to_string(),
        p => format!("foxglove_bind = \"127.0.0.1:{p}\""),
    };
    let mut text = text
        .replacen(
            "bind = \"127.0.0.1:8080\"",
            &format!("bind = \"127.0.0.1:{}\"", ports.page),
            1,
        )
        .replacen("foxglove_bind = \"127.0.0.1:8765\"", &fox, 1);
    assert!(
        text.contains(&format!("bind = \"127.0.0.1:{}\"", ports.page)) && text.contains(&fox),
        "deploy/config/tandem.toml no longer has the [console] lines this test rewrites"
    );
    let section = text
        .find("\n[console]")
        .expect("deploy/config/tandem.toml has [console]");
    for (key, line) in extra {
        let start = section
            + text[section..]
                .find(&format!("\n{key} = "))
                .unwrap_or_else(|| {
                    panic!("[console] of deploy/config/tandem.toml has no `{key} = ` line")
                });
        let end = text[start + 1..]
            .find('\n')
            .map_or(text.len(), |e| start + 1 + e);
        text.replace_range(start + 1..end, line);
    }
    let path = dir.join("console.toml");
    std::fs::write(&path, text).expect("write the test's config");
    path.to_str().unwrap().to_string()
}

/// One HTTP/1.1 request to the console on loopback: status and body, or
/// None when it did not answer.
pub fn http(port: u16, method: &str, path: &str, body: &str, token: &str) -> Option<(u16, String)> {
    let mut s = TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(5))).ok()?;
    let auth = if token.is_empty() {
        String::new()
    } else {
        format!("Authorization: Bearer {token}\r\n")
    };
    let req = format!(
        "{method} {path} HTTP/1.1\r\nHost: 127.0.0.1\r\n{auth}Content-Type: application/json\r\nContent-Length: {}\r\n\r\n{body}",
        body.len()
    );
    s.write_all(req.as_bytes()).ok()?;
    let mut out = Vec::new();
    s.read_to_end(&mut out).ok()?;
    let text = String::from_utf8_lossy(&out).into_owned();
    let (head, body) = text.split_once("\r\n\r\n")?;
    let code = head.split(' ').nth(1)?.parse().ok()?;
    Some((code, body.to_string()))
}

/// Waits until the console's status shows trajectory in `mode`; the last
/// answer when it does not within `within`.
pub fn wait_mode(port: u16, mode: &str, within: Duration) -> Result<serde_json::Value, String> {
    let until = Instant::now() + within;
    let mut last = "no answer".to_string();
    while Instant::now() < until {
        if let Some((200, body)) = http(port, "GET", "/api/status", "", "") {
            if let Ok(v) = serde_json::from_str::<serde_json::Value>(&body)
                && v["mode"] == mode
                && v["canio"] == "active"
            {
                return Ok(v);
            }
            last = body;
        }
        std::thread::sleep(Duration::from_millis(200));
    }
    Err(last)
}
