//! The console's HTTP/1.1 server: one thread accepts, one thread per
//! connection (at most `max_clients` at once; one more is answered 503),
//! every response `Connection: close`. Plain TCP on loopback; TLS
//! (rustls) when `[console] tls_cert`/`tls_key` are set, required with a
//! token on any other address ([`check_access`]).
//!
//! Nothing here touches the pipeline: a request reads the console's model
//! or sends an operator command through the CLI's path; a connection that
//! stalls stalls only its own thread.
use std::io::{ErrorKind, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

/// The longest request head accepted, bytes.
pub const MAX_HEAD: usize = 16 * 1024;
/// The longest request body accepted, bytes.
pub const MAX_BODY: usize = 64 * 1024;
/// How long a client may take to send its request.
pub const REQUEST_TIMEOUT: Duration = Duration::from_secs(5);

/// Whether serving on `bind` is allowed with this token and TLS: on
/// loopback always; elsewhere only with both. Err is one line with the fix.
pub fn check_access(bind: &SocketAddr, token: &str, tls: bool) -> Result<(), String> {
    if bind.ip().is_loopback() {
        return Ok(());
    }
    let mut missing = Vec::new();
    if token.is_empty() {
        missing.push("a token ([console] token = \"…\", e.g. from `openssl rand -hex 16`)");
    }
    if !tls {
        missing.push("TLS ([console] tls_cert and tls_key; docs/console.md has the one-line openssl command)");
    }
    if missing.is_empty() {
        return Ok(());
    }
    Err(format!(
        "tandem-console: refusing to serve on {bind} (not loopback) without {}; set it, or bind 127.0.0.1",
        missing.join(" and ")
    ))
}

/// One parsed request.
#[derive(Debug, Clone, PartialEq)]
pub struct Request {
    pub method: String,
    /// The path without the query.
    pub path: String,
    /// `key=value` pairs of the query, percent-decoded.
    pub query: Vec<(String, String)>,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
    pub peer: SocketAddr,
}

impl Request {
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k.eq_ignore_ascii_case(name))
            .map(|(_, v)| v.as_str())
    }

    pub fn param(&self, name: &str) -> Option<&str> {
        self.query
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }

    /// The token the client sent: `Authorization: Bearer …` or `?token=`.
    pub fn token(&self) -> Option<&str> {
        self.header("authorization")
            .and_then(|v| v.strip_prefix("Bearer "))
            .map(str::trim)
            .or_else(|| self.param("token"))
    }
}

fn percent_decode(s: &str) -> String {
    let hex = |c: u8| (c as char).to_digit(16).map(|d| d as u8);
    let b = s.as_bytes();
    let mut out = Vec::with_capacity(b.len());
    let mut i = 0;
    while i < b.len() {
        match (
            b[i],
            b.get(i + 1).copied().and_then(hex),
            b.get(i + 2).copied().and_then(hex),
        ) {
            (b'+', _, _) => out.push(b' '),
            (b'%', Some(h), Some(l)) => {
                out.push(h << 4 | l);
                i += 2;
            }
            (c, _, _) => out.push(c),
        }
        i += 1;
    }
    String::from_utf8_lossy(&out).into_owned()
}

/// Splits `target` into the path and its decoded query pairs.
pub fn split_target(target: &str) -> (String, Vec<(String, String)>) {
    let (path, q) = target.split_once('?').unwrap_or((target, ""));
    let query = q
        .split('&')
        .filter(|p| !p.is_empty())
        .map(|p| {
            let (k, v) = p.split_once('=').unwrap_or((p, ""));
            (percent_decode(k), percent_decode(v))
        })
        .collect();
    (path.to_string(), query)
}

/// Why a request could not be read; answered with the status and closed.
#[derive(Debug, PartialEq)]
pub enum ReadError {
    /// The client closed or timed out before a whole request.
    Gone,
    Bad(u16, String),
}

/// Reads one request from `s` (head, then a `Content-Length` body).
pub fn read_request(s: &mut impl Read, peer: SocketAddr) -> Result<Request, ReadError> {
    let mut buf = Vec::with_capacity(2048);
    let mut chunk = [0u8; 4096];
    let head_len = loop {
        if let Some(p) = buf.windows(4).position(|w| w == b"\r\n\r\n") {
            break p + 4;
        }
        if buf.len() > MAX_HEAD {
            return Err(ReadError::Bad(
                431,
                format!("request head over {MAX_HEAD} bytes"),
            ));
        }
        match s.read(&mut chunk) {
            Ok(0) => return Err(ReadError::Gone),
            Ok(n) => buf.extend_from_slice(&chunk[..n]),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(_) => return Err(ReadError::Gone),
        }
    };
    let mut headers = [httparse::EMPTY_HEADER; 48];
    let mut req = httparse::Request::new(&mut headers);
    match req.parse(&buf[..head_len]) {
        Ok(httparse::Status::Complete(_)) => {}
        _ => return Err(ReadError::Bad(400, "malformed request head".into())),
    }
    let method = req.method.unwrap_or("").to_string();
    let (path, query) = split_target(req.path.unwrap_or("/"));
    let headers: Vec<(String, String)> = req
        .headers
        .iter()
        .map(|h| {
            (
                h.name.to_string(),
                String::from_utf8_lossy(h.value).into_owned(),
            )
        })
        .collect();
    let length = headers
        .iter()
        .find(|(k, _)| k.eq_ignore_ascii_case("content-length"))
        .map(|(_, v)| v.trim().parse::<usize>())
        .transpose()
        .map_err(|_| ReadError::Bad(400, "Content-Length is not a number".into()))?
        .unwrap_or(0);
    if length > MAX_BODY {
        return Err(ReadError::Bad(
            413,
            format!("request body over {MAX_BODY} bytes"),
        ));
    }
    let mut body = buf[head_len..].to_vec();
    while body.len() < length {
        match s.read(&mut chunk) {
            Ok(0) => return Err(ReadError::Gone),
            Ok(n) => body.extend_from_slice(&chunk[..n]),
            Err(e) if e.kind() == ErrorKind::Interrupted => {}
            Err(_) => return Err(ReadError::Gone),
        }
    }
    body.truncate(length);
    Ok(Request {
        method,
        path,
        query,
        headers,
        body,
        peer,
    })
}

/// An answer: status, content type, body.
pub struct Response {
    pub status: u16,
    pub content_type: &'static str,
    pub body: Vec<u8>,
}

impl Response {
    pub fn json(status: u16, body: String) -> Response {
        Response {
            status,
            content_type: "application/json",
            body: body.into_bytes(),
        }
    }

    /// `{"ok":false,"error":…}` with `status`.
    pub fn error(status: u16, message: &str) -> Response {
        Response::json(
            status,
            serde_json::json!({"ok": false, "error": message}).to_string(),
        )
    }
}

fn reason(status: u16) -> &'static str {
    match status {
        200 => "OK",
        400 => "Bad Request",
        401 => "Unauthorized",
        404 => "Not Found",
        405 => "Method Not Allowed",
        409 => "Conflict",
        413 => "Payload Too Large",
        422 => "Unprocessable Entity",
        431 => "Request Header Fields Too Large",
        503 => "Service Unavailable",
        _ => "Error",
    }
}

/// Writes `r` with `Connection: close`.
pub fn write_response(s: &mut impl Write, r: &Response) -> std::io::Result<()> {
    let head = format!(
        "HTTP/1.1 {} {}\r\nContent-Type: {}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nX-Content-Type-Options: nosniff\r\nConnection: close\r\n\r\n",
        r.status,
        reason(r.status),
        r.content_type,
        r.body.len()
    );
    s.write_all(head.as_bytes())?;
    s.write_all(&r.body)?;
    s.flush()
}

/// The head of a Server-Sent Events stream.
pub const SSE_HEAD: &[u8] = b"HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-store\r\nX-Accel-Buffering: no\r\nConnection: close\r\n\r\n";

/// A connection, plain or TLS.
pub type Conn = Box<dyn ReadWrite + Send>;
pub trait ReadWrite: Read + Write {}
impl<T: Read + Write> ReadWrite for T {}

/// What the server calls for each connection once accepted (and, with
/// TLS, wrapped): it reads the request and answers.
pub type Handler = Arc<dyn Fn(Conn, SocketAddr) + Send + Sync>;

/// The listening server; dropping it without [`Server::stop`] leaves the
/// threads to the process's exit.
pub struct Server {
    pub addr: SocketAddr,
    stop: Arc<AtomicBool>,
    accept: Option<JoinHandle<()>>,
    /// The sockets of the open connections, shut down at stop so a thread
    /// blocked on a client that never reads ends too.
    open: Arc<Mutex<Vec<(u64, TcpStream)>>>,
}

/// The kernel's send buffer of a connection, bytes: a page that stops
/// reading holds at most this much, and its queue in the console fills (and
/// counts drops) within a second instead of after megabytes.
pub const SEND_BUFFER: i32 = 64 * 1024;

fn small_send_buffer(s: &TcpStream) {
    use std::os::fd::AsRawFd;
    // SAFETY: setsockopt on an open socket with a pointer to a live int.
    unsafe {
        libc::setsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&SEND_BUFFER as *const i32).cast(),
            std::mem::size_of::<i32>() as libc::socklen_t,
        );
    }
}

/// The rustls config of `cert`/`key` (PEM files).
pub fn tls_config(cert: &str, key: &str) -> Result<Arc<rustls::ServerConfig>, String> {
    use rustls::pki_types::pem::PemObject;
    use rustls::pki_types::{CertificateDer, PrivateKeyDer};
    let certs: Vec<CertificateDer<'static>> = CertificateDer::pem_file_iter(cert)
        .and_then(|i| i.collect::<Result<_, _>>())
        .map_err(|e| format!("tandem-console: cannot read the certificate {cert} ({e}); give a PEM certificate chain as [console] tls_cert"))?;
    if certs.is_empty() {
        return Err(format!(
            "tandem-console: {cert} holds no certificate; give a PEM certificate chain as [console] tls_cert"
        ));
    }
    let key = PrivateKeyDer::from_pem_file(key).map_err(|e| {
        format!("tandem-console: cannot read the private key {key} ({e}); give its PEM key as [console] tls_key")
    })?;
    // ring builds without a C toolchain beyond cc (aws-lc-rs needs cmake);
    // its key exchange is the classical X25519/ECDHE, enough for a lab LAN.
    #[allow(deprecated)]
    let provider = Arc::new(rustls::crypto::ring::default_provider());
    rustls::ServerConfig::builder_with_provider(provider)
        .with_safe_default_protocol_versions()
        .and_then(|b| b.with_no_client_auth().with_single_cert(certs, key))
        .map(Arc::new)
        .map_err(|e| format!("tandem-console: the certificate and key do not make a TLS identity ({e}); give a matching pair"))
}

impl Server {
    /// Binds `addr` and serves each connection with `handler` on a thread
    /// of its own, at most `max_clients` at once.
    pub fn start(
        addr: SocketAddr,
        tls: Option<Arc<rustls::ServerConfig>>,
        max_clients: usize,
        handler: Handler,
    ) -> Result<Server, String> {
        // Connections being served now.
        let active = Arc::new(AtomicUsize::new(0));
        let listener = TcpListener::bind(addr).map_err(|e| {
            format!("tandem-console: cannot listen on {addr} ({e}); free the port or set another [console] bind")
        })?;
        let addr = listener.local_addr().map_err(|e| e.to_string())?;
        listener
            .set_nonblocking(true)
            .map_err(|e| format!("tandem-console: {e}"))?;
        let stop = Arc::new(AtomicBool::new(false));
        let open: Arc<Mutex<Vec<(u64, TcpStream)>>> = Arc::new(Mutex::new(Vec::new()));
        let (stop2, open2) = (stop.clone(), open.clone());
        let accept = std::thread::Builder::new()
            .name("console-accept".into())
            .spawn(move || {
                let mut next_id = 0u64;
                while !stop2.load(Ordering::Relaxed) {
                    let (tcp, peer) = match listener.accept() {
                        Ok(c) => c,
                        Err(e) if e.kind() == ErrorKind::WouldBlock => {
                            std::thread::sleep(Duration::from_millis(20));
                            continue;
                        }
                        Err(_) => {
                            std::thread::sleep(Duration::from_millis(20));
                            continue;
                        }
                    };
                    let _ = tcp.set_nonblocking(false);
                    let _ = tcp.set_nodelay(true);
                    let _ = tcp.set_read_timeout(Some(REQUEST_TIMEOUT));
                    small_send_buffer(&tcp);
                    if active.load(Ordering::Relaxed) >= max_clients {
                        let mut t = tcp;
                        let r = Response::error(503, &format!("the console serves {max_clients} connections at once; close another page or raise [console] max_clients"));
                        if tls.is_none() {
                            let _ = write_response(&mut t, &r);
                        }
                        let _ = t.shutdown(Shutdown::Both);
                        continue;
                    }
                    active.fetch_add(1, Ordering::Relaxed);
                    next_id += 1;
                    let id = next_id;
                    if let Ok(clone) = tcp.try_clone() {
                        open2.lock().unwrap_or_else(|p| p.into_inner()).push((id, clone));
                    }
                    let (handler, tls, open3, active2) =
                        (handler.clone(), tls.clone(), open2.clone(), active.clone());
                    let spawned = std::thread::Builder::new()
                        .name("console-conn".into())
                        .spawn(move || {
                            let conn: Option<Conn> = match tls {
                                None => Some(Box::new(tcp)),
                                Some(cfg) => rustls::ServerConnection::new(cfg)
                                    .ok()
                                    .map(|c| Box::new(rustls::StreamOwned::new(c, tcp)) as Conn),
                            };
                            if let Some(conn) = conn {
                                handler(conn, peer);
                            }
                            open3
                                .lock()
                                .unwrap_or_else(|p| p.into_inner())
                                .retain(|(i, _)| *i != id);
                            active2.fetch_sub(1, Ordering::Relaxed);
                        });
                    if spawned.is_err() {
                        active.fetch_sub(1, Ordering::Relaxed);
                    }
                }
            })
            .map_err(|e| format!("tandem-console: cannot start the accept thread: {e}"))?;
        Ok(Server {
            addr,
            stop,
            accept: Some(accept),
            open,
        })
    }

    /// Stops accepting and shuts every open connection down.
    pub fn stop(mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(a) = self.accept.take() {
            let _ = a.join();
        }
        for (_, s) in self
            .open
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .drain(..)
        {
            let _ = s.shutdown(Shutdown::Both);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn peer() -> SocketAddr {
        "127.0.0.1:1".parse().unwrap()
    }

    #[test]
    fn a_request_is_read_with_its_query_headers_and_body() {
        let raw = b"POST /api/command?x=1&name=Z%20soft HTTP/1.1\r\nHost: a\r\nContent-Length: 5\r\nAuthorization: Bearer abc\r\n\r\nhello";
        let r = read_request(&mut &raw[..], peer()).unwrap();
        assert_eq!(r.method, "POST");
        assert_eq!(r.path, "/api/command");
        assert_eq!(r.param("name"), Some("Z soft"));
        assert_eq!(r.body, b"hello");
        assert_eq!(r.token(), Some("abc"));
    }

    #[test]
    fn malformed_short_and_huge_requests_are_refused_not_crashed_on() {
        assert!(matches!(
            read_request(&mut &b"\x00\x01garbage\r\n\r\n"[..], peer()),
            Err(ReadError::Bad(400, _))
        ));
        assert_eq!(
            read_request(&mut &b"GET / HTTP/1.1\r\n"[..], peer()),
            Err(ReadError::Gone)
        );
        let big = format!(
            "POST / HTTP/1.1\r\nContent-Length: {}\r\n\r\n",
            MAX_BODY + 1
        );
        assert!(matches!(
            read_request(&mut big.as_bytes(), peer()),
            Err(ReadError::Bad(413, _))
        ));
        let mut head = b"GET / HTTP/1.1\r\nX: ".to_vec();
        head.extend(std::iter::repeat_n(b'a', MAX_HEAD + 10));
        assert!(matches!(
            read_request(&mut &head[..], peer()),
            Err(ReadError::Bad(431, _))
        ));
        let (_, q) = split_target("/x?a=%zz&b=%4&c");
        assert_eq!(q[0].1, "%zz");
        assert_eq!(q[2], ("c".to_string(), String::new()));
    }

    #[test]
    fn only_loopback_serves_without_token_and_tls() {
        let lo: SocketAddr = "127.0.0.1:8080".parse().unwrap();
        let any: SocketAddr = "0.0.0.0:8080".parse().unwrap();
        assert!(check_access(&lo, "", false).is_ok());
        let e = check_access(&any, "", false).unwrap_err();
        assert!(
            e.contains("token") && e.contains("TLS") && e.contains("127.0.0.1"),
            "{e}"
        );
        assert!(!e.contains('\n'));
        let e = check_access(&any, "secret", false).unwrap_err();
        assert!(!e.contains("a token") && e.contains("TLS"), "{e}");
        assert!(check_access(&any, "secret", true).is_ok());
    }
}
