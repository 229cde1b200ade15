//! The page's routes: the embedded assets, the live stream, the commands
//! and the impedance curve. Every command goes the CLI's way
//! (`tandem_supervisor::ops`: the same validation, the run's relay, the
//! acting service's acknowledgement, the same one-line answers).
use std::io::Write;
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, RecvTimeoutError, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use serde_json::{Value, json};
use tandem_config::Config;
use tandem_contract::Joint;
use tandem_contract::codes::CommandKind;
use tandem_control::DT_CONTROL_S;
use tandem_control::impedance::{ImpedanceParams, discrete_response};
use tandem_supervisor::ops::{self, ImpedanceSet, SetCommand};
use tandem_supervisor::recorder::RecorderChild;

use crate::http::{Conn, ReadError, Request, Response, SSE_HEAD, read_request, write_response};
use crate::model::{Cursor, Model, WINDOW_S};

/// Stream events queued per page before further ones are dropped (and
/// counted): about 1.3 s of frames.
pub const CLIENT_QUEUE: usize = 64;
/// A frame of new samples this often, ms.
pub const FRAME_MS: u64 = 20;
/// A status event every this many frames.
pub const STATUS_EVERY: u64 = 10;

/// The counters the console reports (page, `tandem status`, Foxglove).
#[derive(Debug, Default)]
pub struct Counters {
    /// Stream events dropped because a page's queue was full.
    pub stream_dropped: AtomicU64,
    /// Messages the Foxglove server dropped for slow clients.
    pub foxglove_dropped: AtomicU64,
    /// Streams open now.
    pub streams: AtomicUsize,
    /// Requests refused (unauthorised, malformed, unknown).
    pub refused: AtomicU64,
}

/// A running recording started from the page.
struct Recording {
    child: RecorderChild,
    file: String,
}

/// What every thread of the console shares.
pub struct App {
    pub config: Config,
    /// The `--config` the console was started with (handed to a recorder).
    pub config_path: Option<String>,
    pub sim: bool,
    pub model: Mutex<Model>,
    pub counters: Counters,
    /// The queues of the open streams.
    clients: Mutex<Vec<SyncSender<Arc<String>>>>,
    recording: Mutex<Option<Recording>>,
    pub stopping: AtomicBool,
    /// A command was answered: the next frame carries a status event too,
    /// so the page shows its effect (can-io safe after an e-stop) within a
    /// frame, not at the next 200 ms status.
    status_now: AtomicBool,
    /// Directory of the console's binary (the recorder sits beside it).
    pub bin_dir: std::path::PathBuf,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

impl App {
    pub fn new(config: Config, config_path: Option<String>, sim: bool) -> App {
        let bin_dir = std::env::current_exe()
            .ok()
            .and_then(|p| p.parent().map(|d| d.to_path_buf()))
            .unwrap_or_default();
        App {
            config,
            config_path,
            sim,
            model: Mutex::new(Model::new()),
            counters: Counters::default(),
            clients: Mutex::new(Vec::new()),
            recording: Mutex::new(None),
            stopping: AtomicBool::new(false),
            status_now: AtomicBool::new(false),
            bin_dir,
        }
    }

    pub fn model(&self) -> MutexGuard<'_, Model> {
        lock(&self.model)
    }

    /// The console's own part of the status event.
    pub fn console_json(&self) -> String {
        let rec = lock(&self.recording);
        let c = &self.counters;
        let json = json!({
            "drops": {
                "stream": c.stream_dropped.load(Ordering::Relaxed),
                "foxglove": c.foxglove_dropped.load(Ordering::Relaxed),
                "missed": self.model().missed.iter().sum::<u64>(),
                "clients": c.streams.load(Ordering::Relaxed),
                "refused_requests": c.refused.load(Ordering::Relaxed),
            },
            "recording": {
                "active": rec.is_some(),
                "file": rec.as_ref().map(|r| r.file.clone()),
            },
        })
        .to_string();
        // The members without the object's own braces (spliced into the
        // status event).
        json[1..json.len() - 1].to_string()
    }

    /// Offers `event` to every stream; a full queue drops it (counted), a
    /// closed one is forgotten.
    fn broadcast(&self, event: Arc<String>) {
        lock(&self.clients).retain(|tx| match tx.try_send(event.clone()) {
            Ok(()) => true,
            Err(TrySendError::Full(_)) => {
                self.counters.stream_dropped.fetch_add(1, Ordering::Relaxed);
                true
            }
            Err(TrySendError::Disconnected(_)) => false,
        });
    }

    /// The frame producer: every [`FRAME_MS`] the samples since the last
    /// frame, every [`STATUS_EVERY`] frames the status, to every stream.
    pub fn produce(&self, now_ns: impl Fn() -> u64) {
        let mut cursor: Cursor = self.model().end();
        let mut buf = String::new();
        let mut n = 0u64;
        while !self.stopping.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(FRAME_MS));
            {
                let m = self.model();
                m.frame(&mut cursor, &mut buf);
                // Sent under the model's lock: a stream that joins in
                // between has its backfill end exactly where this frame
                // starts.
                self.broadcast(Arc::new(format!("data: {buf}\n\n")));
            }
            n += 1;
            if n.is_multiple_of(STATUS_EVERY) || self.status_now.swap(false, Ordering::Relaxed) {
                let console = self.console_json();
                let status = self.model().status_json(now_ns(), &console);
                self.broadcast(Arc::new(format!("event: status\ndata: {status}\n\n")));
            }
        }
    }

    /// A new stream: the whole window so far, then every frame after it.
    fn join(&self) -> (Arc<String>, Receiver<Arc<String>>) {
        let (tx, rx) = sync_channel(CLIENT_QUEUE);
        let m = self.model();
        let mut buf = String::new();
        m.frame(&mut Cursor::default(), &mut buf);
        lock(&self.clients).push(tx);
        (Arc::new(format!("data: {buf}\n\n")), rx)
    }
}

/// Compares the token in constant time over its length.
fn token_ok(expected: &str, given: Option<&str>) -> bool {
    let Some(g) = given else { return false };
    let (a, b) = (expected.as_bytes(), g.as_bytes());
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Serves one connection: reads its request and answers it (a stream
/// keeps the connection until the page leaves or the console stops).
pub fn serve_connection(app: &App, mut conn: Conn, peer: SocketAddr) {
    let req = match read_request(&mut conn, peer) {
        Ok(r) => r,
        Err(ReadError::Gone) => return,
        Err(ReadError::Bad(status, why)) => {
            app.counters.refused.fetch_add(1, Ordering::Relaxed);
            let _ = write_response(&mut conn, &Response::error(status, &why));
            return;
        }
    };
    if req.method == "GET" && req.path == "/api/stream" && authorised(app, &req) {
        stream(app, conn);
    } else {
        let r = route(app, &req);
        if r.status >= 400 {
            app.counters.refused.fetch_add(1, Ordering::Relaxed);
        }
        let _ = write_response(&mut conn, &r);
    }
}

fn authorised(app: &App, req: &Request) -> bool {
    let t = &app.config.console.token;
    t.is_empty() || token_ok(t, req.token())
}

fn stream(app: &App, mut conn: Conn) {
    let (first, rx) = app.join();
    app.counters.streams.fetch_add(1, Ordering::Relaxed);
    let mut write = |e: &str| conn.write_all(e.as_bytes()).and_then(|_| conn.flush());
    if write(std::str::from_utf8(SSE_HEAD).unwrap_or("")).is_ok() && write(&first).is_ok() {
        loop {
            match rx.recv_timeout(Duration::from_millis(500)) {
                Ok(e) => {
                    if write(&e).is_err() {
                        break;
                    }
                }
                Err(RecvTimeoutError::Timeout) if !app.stopping.load(Ordering::Relaxed) => {}
                Err(_) => break,
            }
        }
    }
    app.counters.streams.fetch_sub(1, Ordering::Relaxed);
}

macro_rules! asset {
    ($path:literal, $type:literal) => {
        (
            concat!("/assets/", $path),
            $type,
            include_bytes!(concat!("../assets/", $path)).as_slice(),
        )
    };
}

/// The page's files, embedded (lab PCs are often offline).
const ASSETS: &[(&str, &str, &[u8])] = &[
    asset!("index.html", "text/html; charset=utf-8"),
    asset!("app.js", "text/javascript; charset=utf-8"),
    asset!("app.css", "text/css; charset=utf-8"),
    asset!(
        "vendor/uplot/uPlot.iife.min.js",
        "text/javascript; charset=utf-8"
    ),
    asset!("vendor/uplot/uPlot.min.css", "text/css; charset=utf-8"),
    asset!("vendor/uplot/LICENSE", "text/plain; charset=utf-8"),
];

/// The answer to every request but the stream.
pub fn route(app: &App, req: &Request) -> Response {
    let path = if req.path == "/" {
        "/assets/index.html"
    } else {
        req.path.as_str()
    };
    if let Some((_, kind, body)) = ASSETS.iter().find(|(p, _, _)| *p == path) {
        if req.method != "GET" {
            return Response::error(405, "use GET for the page's files");
        }
        return Response {
            status: 200,
            content_type: kind,
            body: body.to_vec(),
        };
    }
    if !path.starts_with("/api/") {
        return Response::error(404, &format!("no page {path}; open / for the console"));
    }
    if !authorised(app, req) {
        return Response::error(
            401,
            "missing or wrong token; enter the console's token ([console] token of the run's config)",
        );
    }
    match (req.method.as_str(), path) {
        ("GET", "/api/config") => Response::json(200, config_json(app).to_string()),
        ("GET", "/api/status") => {
            let console = app.console_json();
            Response::json(
                200,
                app.model()
                    .status_json(tandem_rt::clock::monotonic_ns(), &console),
            )
        }
        ("GET", "/api/impedance_curve") => impedance_curve(req),
        ("POST", "/api/command") => {
            let answer = command(app, req);
            app.status_now.store(true, Ordering::Relaxed);
            match answer {
                Ok(message) => {
                    Response::json(200, json!({"ok": true, "message": message}).to_string())
                }
                Err(e) => Response::error(422, &e),
            }
        }
        (_, "/api/command") => Response::error(405, "send commands with POST"),
        _ => Response::error(404, &format!("no API {path}; see docs/console.md")),
    }
}

fn config_json(app: &App) -> Value {
    let joints: Vec<Value> = Joint::ALL
        .into_iter()
        .map(|j| json!({"name": j.name(), "abbr": j.abbreviation()}))
        .collect();
    let profiles: Vec<Value> = app
        .config
        .profiles
        .iter()
        .map(|(n, p)| json!({"name": n, "k_low": p.k_low, "k_high": p.k_high, "f_cut": p.f_cut_hz}))
        .collect();
    json!({
        "joints": joints,
        "profiles": profiles,
        "modes": ["transparent", "imu", "playback"],
        "window_s": WINDOW_S,
        "auth": !app.config.console.token.is_empty(),
        "sim": app.sim,
    })
}

/// Points of the magnitude curve, log-spaced from 0.05 Hz to 0.9 × Nyquist.
const CURVE_POINTS: usize = 120;

fn number(v: Option<&str>, name: &str) -> Result<f64, String> {
    let s = v.ok_or_else(|| format!("{name} is missing; give it as a number"))?;
    s.trim()
        .parse::<f64>()
        .map_err(|_| format!("{name} `{s}` is not a number; give a number"))
}

/// |Z| and phase of the difference equation the impedance stage runs at
/// 100 Hz, for the values under the therapist's finger, before they are
/// applied.
fn impedance_curve(req: &Request) -> Response {
    let p = (|| -> Result<ImpedanceParams, String> {
        let p = ImpedanceParams {
            k_low_nm_per_rad: number(req.param("k_low"), "k_low")?,
            k_high_nm_per_rad: number(req.param("k_high"), "k_high")?,
            f_cut_hz: number(req.param("f_cut"), "f_cut")?,
        };
        p.validate().map_err(|e| e.to_string())?;
        Ok(p)
    })();
    let p = match p {
        Ok(p) => p,
        Err(e) => return Response::error(400, &e),
    };
    let (lo, hi) = (0.05f64, 0.9 * 0.5 / DT_CONTROL_S);
    let mut f = Vec::with_capacity(CURVE_POINTS);
    let mut mag = Vec::with_capacity(CURVE_POINTS);
    let mut phase = Vec::with_capacity(CURVE_POINTS);
    for i in 0..CURVE_POINTS {
        let fi = lo * (hi / lo).powf(i as f64 / (CURVE_POINTS - 1) as f64);
        let (m, ph) = discrete_response(p, fi, DT_CONTROL_S);
        f.push(fi);
        mag.push(m);
        phase.push(ph);
    }
    Response::json(
        200,
        json!({"f_hz": f, "magnitude": mag, "phase_deg": phase}).to_string(),
    )
}

fn field<'a>(v: &'a Value, name: &str) -> Result<&'a Value, String> {
    v.get(name)
        .ok_or_else(|| format!("the command has no `{name}`; see docs/console.md for its fields"))
}

fn text<'a>(v: &'a Value, name: &str) -> Result<&'a str, String> {
    field(v, name)?
        .as_str()
        .ok_or_else(|| format!("`{name}` must be a string"))
}

fn num(v: &Value, name: &str) -> Result<f64, String> {
    let f = field(v, name)?;
    f.as_f64()
        .or_else(|| f.as_str().and_then(|s| s.trim().parse().ok()))
        .ok_or_else(|| format!("`{name}` must be a number, not {f}"))
}

/// Carries out one command of the page; its answer line, or the refusal.
pub fn command(app: &App, req: &Request) -> Result<String, String> {
    let v: Value = serde_json::from_slice(&req.body)
        .map_err(|e| format!("the command is not JSON ({e}); send e.g. {{\"kind\":\"estop\"}}"))?;
    let kind = text(&v, "kind")?;
    let set = |s: SetCommand| ops::set_line(&app.config, &s);
    match kind {
        "estop" => {
            let r = ops::estop_line(CommandKind::EStop);
            eprintln!(
                "console: e-stop from {}: {}",
                req.peer,
                r.as_ref().unwrap_or_else(|e| e)
            );
            r
        }
        "resume" => {
            let r = ops::resume_line();
            eprintln!(
                "console: resume from {}: {}",
                req.peer,
                r.as_ref().unwrap_or_else(|e| e)
            );
            r
        }
        "mode" => set(SetCommand::Mode {
            mode: text(&v, "mode")?.to_string(),
        }),
        "profile" => set(SetCommand::Profile {
            name: text(&v, "name")?.to_string(),
        }),
        "impedance" => {
            let joints = match v.get("joints") {
                None | Some(Value::Null) => Vec::new(),
                Some(Value::Array(a)) => a
                    .iter()
                    .map(|j| {
                        j.as_str()
                            .map(str::to_string)
                            .ok_or("`joints` must be joint names")
                    })
                    .collect::<Result<_, _>>()?,
                Some(_) => {
                    return Err("`joints` must be a list of joint names, e.g. [\"RH\"]".into());
                }
            };
            set(SetCommand::Impedance(ImpedanceSet {
                joint: joints,
                k_low: num(&v, "k_low")?,
                k_high: num(&v, "k_high")?,
                f_cut: num(&v, "f_cut")?,
            }))
        }
        "record" => match text(&v, "action")? {
            "start" => start_recording(app),
            "stop" => stop_recording(app),
            a => Err(format!("unknown record action `{a}`; use start or stop")),
        },
        k => Err(format!(
            "unknown command `{k}`; use estop, resume, mode, profile, impedance or record"
        )),
    }
}

fn start_recording(app: &App) -> Result<String, String> {
    let mut rec = lock(&app.recording);
    if let Some(r) = rec.as_ref() {
        return Err(format!("already recording into {}; stop it first", r.file));
    }
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs());
    let dir = std::path::Path::new(&app.config.console.record_dir);
    let file = dir.join(format!("tandem-{secs}.mcap"));
    let bin = RecorderChild::check(&app.bin_dir, &file)?;
    let config = app.config_path.as_deref().map(std::path::Path::new);
    let (child, line) = RecorderChild::start(&bin, config, &file)?;
    let file = file.display().to_string();
    *rec = Some(Recording { child, file });
    Ok(line)
}

fn stop_recording(app: &App) -> Result<String, String> {
    let r = lock(&app.recording)
        .take()
        .ok_or("no recording is running; start one first")?;
    Ok(r.child.stop())
}

/// Stops a recording still running when the console stops.
pub fn finish_recording(app: &App) -> Option<String> {
    lock(&app.recording).take().map(|r| r.child.stop())
}

/// A recorder that died is forgotten (its line says how to recover).
pub fn poll_recording(app: &App) -> Option<String> {
    let mut rec = lock(&app.recording);
    let line = rec.as_mut()?.child.poll()?;
    *rec = None;
    Some(line)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn app() -> App {
        App::new(Config::embedded(), None, true)
    }

    fn get(path: &str) -> Request {
        let (path, query) = crate::http::split_target(path);
        Request {
            method: "GET".into(),
            path,
            query,
            headers: vec![],
            body: vec![],
            peer: "127.0.0.1:9".parse().unwrap(),
        }
    }

    #[test]
    fn the_page_and_its_library_are_served_from_the_binary() {
        let a = app();
        let r = route(&a, &get("/"));
        assert_eq!(
            (r.status, r.content_type),
            (200, "text/html; charset=utf-8")
        );
        assert!(String::from_utf8_lossy(&r.body).contains("uPlot.iife.min.js"));
        let r = route(&a, &get("/assets/vendor/uplot/uPlot.iife.min.js"));
        assert_eq!(r.status, 200);
        assert!(r.body.len() > 10_000);
        assert_eq!(route(&a, &get("/nothing")).status, 404);
    }

    #[test]
    fn the_curve_is_the_stages_own_response_and_bad_values_are_refused() {
        let a = app();
        let r = route(&a, &get("/api/impedance_curve?k_low=100&k_high=20&f_cut=1"));
        assert_eq!(r.status, 200);
        let v: Value = serde_json::from_slice(&r.body).unwrap();
        let m = v["magnitude"].as_array().unwrap();
        assert_eq!(m.len(), CURVE_POINTS);
        // Low frequencies see k_low, high ones approach k_high.
        assert!((m[0].as_f64().unwrap() - 100.0).abs() < 1.0, "{}", m[0]);
        assert!((m[CURVE_POINTS - 1].as_f64().unwrap() - 20.0).abs() < 5.0);
        let r = route(&a, &get("/api/impedance_curve?k_low=-1&k_high=20&f_cut=1"));
        assert_eq!(r.status, 400);
        let v: Value = serde_json::from_slice(&r.body).unwrap();
        assert!(v["error"].as_str().unwrap().contains("k_low"), "{v}");
        let r = route(&a, &get("/api/impedance_curve?k_low=abc&k_high=20&f_cut=1"));
        assert_eq!(r.status, 400);
    }

    #[test]
    fn a_token_guards_the_api_but_not_the_page() {
        let mut config = Config::embedded();
        config.console.token = "s3cret".into();
        let a = App::new(config, None, false);
        assert_eq!(route(&a, &get("/api/config")).status, 401);
        assert_eq!(route(&a, &get("/api/config?token=wrong")).status, 401);
        assert_eq!(route(&a, &get("/api/config?token=s3cret")).status, 200);
        let mut r = get("/api/config");
        r.headers
            .push(("Authorization".into(), "Bearer s3cret".into()));
        assert_eq!(route(&a, &r).status, 200);
        assert_eq!(route(&a, &get("/")).status, 200);
    }

    #[test]
    fn malformed_commands_are_refused_in_one_line_before_anything_is_sent() {
        let a = app();
        let post = |body: &str| {
            let mut r = get("/api/command");
            r.method = "POST".into();
            r.body = body.as_bytes().to_vec();
            route(&a, &r)
        };
        for (body, says) in [
            ("not json", "not JSON"),
            ("{}", "`kind`"),
            ("{\"kind\":\"fly\"}", "unknown command"),
            ("{\"kind\":\"mode\",\"mode\":\"dance\"}", "unknown mode"),
            (
                "{\"kind\":\"profile\",\"name\":\"Z_nope\"}",
                "unknown impedance profile",
            ),
            (
                "{\"kind\":\"impedance\",\"k_low\":-5,\"k_high\":1,\"f_cut\":1}",
                "k_low",
            ),
            (
                "{\"kind\":\"impedance\",\"joints\":[\"XX\"],\"k_low\":5,\"k_high\":1,\"f_cut\":1}",
                "unknown joint",
            ),
            (
                "{\"kind\":\"impedance\",\"k_low\":\"x\",\"k_high\":1,\"f_cut\":1}",
                "must be a number",
            ),
            ("{\"kind\":\"record\",\"action\":\"stop\"}", "no recording"),
        ] {
            let r = post(body);
            assert_eq!(r.status, 422, "{body}");
            let v: Value = serde_json::from_slice(&r.body).unwrap();
            let e = v["error"].as_str().unwrap();
            assert!(e.contains(says) && !e.contains('\n'), "{body}: {e}");
        }
    }

    #[test]
    fn the_status_event_is_json_with_the_consoles_own_counters() {
        let a = app();
        let r = route(&a, &get("/api/status"));
        let v: Value = serde_json::from_slice(&r.body).expect("JSON");
        assert_eq!(v["drops"]["stream"], 0);
        assert_eq!(v["drops"]["refused_requests"], 0);
        assert_eq!(v["recording"]["active"], false);
        assert!(v["recording"]["file"].is_null());
    }

    #[test]
    fn a_full_stream_queue_drops_and_counts_instead_of_waiting() {
        let a = app();
        let (_first, rx) = a.join();
        for _ in 0..CLIENT_QUEUE + 5 {
            a.broadcast(Arc::new("data: {}\n\n".into()));
        }
        assert_eq!(a.counters.stream_dropped.load(Ordering::Relaxed), 5);
        drop(rx);
        a.broadcast(Arc::new("x".into()));
        assert!(lock(&a.clients).is_empty(), "a closed stream is forgotten");
    }
}
