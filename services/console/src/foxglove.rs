//! The Foxglove live stream: a WebSocket server of the `foxglove` crate
//! (subprotocol `foxglove.sdk.v1`) in the console's process. Every topic
//! is a channel with the recorder's name and JSON Schema
//! (`tandem_record::pipeline`), so a layout made on a recording opens the
//! live stream too; `[console] foxglove_decimate` forwards every n-th
//! sample of a channel. The mode, the profile and each joint's impedance
//! are parameters the app can get and set; a set goes the CLI's way
//! (validation, relay, acknowledgement) and its answer or refusal comes
//! back as a status message.
//!
//! The console's loop hands each sample to a bounded queue without waiting
//! ([`Stream::offer`]; a full queue drops and counts); one forwarder
//! thread turns samples into JSON, only for channels a client subscribed.
//! The server keeps a bounded queue per client and drops that client's
//! oldest messages when it does not read (inside the crate, not counted).
//!
//! The stream carries the operator's parameters and has no login: it is
//! served on loopback only (a remote viewer tunnels, e.g. `ssh -L
//! 8765:127.0.0.1:8765 lab-pc`).
use std::net::SocketAddr;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

use foxglove::websocket::{
    AnyClient, Capability, GetParametersResponder, Parameter, ParameterHandler, ParameterValue,
    SetParametersResponder, Status as FoxStatus, StatusLevel,
};
use foxglove::{
    ChannelBuilder, Context, RawChannel, Schema, WebSocketServer, WebSocketServerHandle,
};
use tandem_contract::Joint;
use tandem_contract::codes::{ReferenceSource, ServiceId, decode_name};
use tandem_record::pipeline::{PIPELINE_CHANNELS, Sample};
use tandem_rt::clock::monotonic_ns;
use tandem_supervisor::ops::{self, ImpedanceSet, SetCommand};

use crate::api::App;

/// Samples queued between the console's loop and the forwarder: about a
/// second of every topic of the simulated pipeline.
pub const QUEUE_SAMPLES: usize = 4096;

/// The impedance fields a parameter names: `impedance/<joint>/<field>`.
const FIELDS: [&str; 3] = ["k_low", "k_high", "f_cut"];

/// The server's handle, shared by the stream (which stops it) and the
/// parameter handler (which publishes through it).
type Handle = Arc<Mutex<Option<WebSocketServerHandle>>>;

/// The running stream.
pub struct Stream {
    tx: Option<SyncSender<Sample>>,
    forwarder: Option<JoinHandle<()>>,
    handle: Handle,
    addr: SocketAddr,
    app: Arc<App>,
    /// The channels' context: the server holds it weakly.
    _ctx: Arc<Context>,
}

/// Every n-th sample per channel, from `[console] foxglove_decimate`
/// (keys: the channel names); an unknown name is refused in one line.
pub fn decimation(config: &tandem_config::ConsoleSection) -> Result<Vec<u32>, String> {
    let mut every = vec![1u32; PIPELINE_CHANNELS.len()];
    for (name, n) in &config.foxglove_decimate {
        let i = PIPELINE_CHANNELS
            .iter()
            .position(|(c, _)| c == name)
            .ok_or_else(|| {
                let names: Vec<&str> = PIPELINE_CHANNELS.iter().map(|(c, _)| *c).collect();
                format!(
                    "tandem-console: [console] foxglove_decimate names `{name}`, not a channel; use one of {}",
                    names.join(", ")
                )
            })?;
        every[i] = *n;
    }
    Ok(every)
}

impl Stream {
    /// Starts the server on `[console] foxglove_bind` (`None` when empty).
    pub fn start(app: &Arc<App>) -> Result<Option<Stream>, String> {
        let c = &app.config.console;
        if c.foxglove_bind.is_empty() {
            return Ok(None);
        }
        let addr: SocketAddr = c.foxglove_bind.parse().map_err(|_| {
            format!("tandem-console: [console] foxglove_bind `{}` is not host:port; give e.g. 127.0.0.1:8765, or \"\" for none", c.foxglove_bind)
        })?;
        if !addr.ip().is_loopback() {
            return Err(format!(
                "tandem-console: the Foxglove stream serves loopback only (it has no login), not {addr}; bind it to 127.0.0.1 and tunnel (ssh -L {p}:127.0.0.1:{p} this-host), or set foxglove_bind = \"\"",
                p = addr.port()
            ));
        }
        let every = decimation(c)?;
        let ctx = Context::new();
        let mut channels = Vec::new();
        for (name, fields) in PIPELINE_CHANNELS {
            let schema =
                serde_json::to_vec(&tandem_record::schema(fields)).expect("a schema is JSON");
            let ch = ChannelBuilder::new(*name)
                .message_encoding("json")
                .schema(Schema::new(format!("tandem.{name}"), "jsonschema", schema))
                .context(&ctx)
                .build_raw()
                .map_err(|e| {
                    format!("tandem-console: cannot make the Foxglove channel {name}: {e}")
                })?;
            channels.push(ch);
        }
        let params = Arc::new(Params {
            app: app.clone(),
            handle: Handle::default(),
        });
        let handle = WebSocketServer::new()
            .name("tandem")
            .bind(addr.ip().to_string(), addr.port())
            .context(&ctx)
            .capabilities([Capability::Parameters])
            .parameter_handler(params.clone())
            .start_blocking()
            .map_err(|e| format!("tandem-console: cannot start the Foxglove stream on {addr} ({e}); free the port or set another [console] foxglove_bind"))?;
        let bound = SocketAddr::new(addr.ip(), handle.port());
        *params.handle.lock().unwrap_or_else(|p| p.into_inner()) = Some(handle);
        let (tx, rx) = sync_channel(QUEUE_SAMPLES);
        let forwarder = std::thread::Builder::new()
            .name("console-foxglove".into())
            .spawn(move || forward(rx, channels, every))
            .map_err(|e| format!("tandem-console: cannot start the Foxglove thread: {e}"))?;
        Ok(Some(Stream {
            tx: Some(tx),
            forwarder: Some(forwarder),
            handle: params.handle.clone(),
            addr: bound,
            app: app.clone(),
            _ctx: ctx,
        }))
    }

    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Queues `s` for the stream; a full queue drops it (counted).
    pub fn offer(&self, s: Sample) {
        if let Some(tx) = &self.tx
            && let Err(TrySendError::Full(_)) = tx.try_send(s)
        {
            self.app
                .counters
                .foxglove_dropped
                .fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Ends the forwarder and stops the server.
    pub fn stop(mut self) {
        self.tx.take();
        if let Some(f) = self.forwarder.take() {
            let _ = f.join();
        }
        if let Some(h) = self.handle.lock().unwrap_or_else(|p| p.into_inner()).take() {
            let _ = h.stop();
        }
    }
}

/// The forwarder: each queued sample to its channel, when a client
/// subscribed it and it is the n-th.
fn forward(rx: Receiver<Sample>, channels: Vec<Arc<RawChannel>>, every: Vec<u32>) {
    let mut seen = vec![0u64; channels.len()];
    while let Ok(s) = rx.recv() {
        let i = s.channel();
        seen[i] += 1;
        if !seen[i].is_multiple_of(u64::from(every[i])) || !channels[i].has_sinks() {
            continue;
        }
        if let Ok(bytes) = serde_json::to_vec(&s.to_json()) {
            channels[i].log(&bytes);
        }
    }
}

/// The operator's parameters: `mode`, `profile`, `impedance/<RH…>/<k_low|k_high|f_cut>`.
#[derive(Clone)]
struct Params {
    app: Arc<App>,
    handle: Handle,
}

impl Params {
    /// Every parameter as the newest statuses report it.
    fn current(&self) -> Vec<Parameter> {
        let now = monotonic_ns();
        let m = self.app.model();
        let mut out = Vec::new();
        if let Some(t) = m
            .fresh(now)
            .find(|s| s.service == ServiceId::Trajectory.code())
            && let Some(src) = ReferenceSource::from_u8(t.detail.source_requested)
        {
            out.push(Parameter::string("mode", src.name()));
        }
        if let Some(i) = m
            .fresh(now)
            .find(|s| s.service == ServiceId::Impedance.code())
        {
            if let Some(p) = decode_name(&i.detail.profile).filter(|n| !n.is_empty()) {
                out.push(Parameter::string("profile", p));
            }
            for j in Joint::ALL {
                let w = i.detail.impedance[j.index()];
                let v = [w.k_low_nm_per_rad, w.k_high_nm_per_rad, w.f_cut_hz];
                for (f, x) in FIELDS.iter().zip(v) {
                    out.push(Parameter::float64(
                        format!("impedance/{}/{f}", j.abbreviation()),
                        x,
                    ));
                }
            }
        }
        out
    }

    fn with_server(&self, f: impl FnOnce(&WebSocketServerHandle)) {
        if let Some(h) = self
            .handle
            .lock()
            .unwrap_or_else(|p| p.into_inner())
            .as_ref()
        {
            f(h);
        }
    }
}

fn number(v: &Option<ParameterValue>) -> Option<f64> {
    match v {
        Some(ParameterValue::Float64(f)) => Some(*f),
        Some(ParameterValue::Integer(i)) => Some(*i as f64),
        Some(ParameterValue::String(s)) => s.trim().parse().ok(),
        _ => None,
    }
}

/// The `set` commands a parameter update asks for, given the current
/// values (an impedance parameter sets one field; the joint keeps the
/// other two). Err: one line naming the bad parameter and the fix.
pub fn commands(update: &[Parameter], current: &[Parameter]) -> Result<Vec<SetCommand>, String> {
    let value_of = |name: &str| {
        update
            .iter()
            .chain(current)
            .find(|p| p.name == name)
            .and_then(|p| number(&p.value))
    };
    let mut out = Vec::new();
    let mut joints_done: Vec<&str> = Vec::new();
    for p in update {
        match p.name.as_str() {
            "mode" | "profile" => {
                let Some(ParameterValue::String(s)) = &p.value else {
                    return Err(format!("parameter {} takes a string", p.name));
                };
                out.push(if p.name == "mode" {
                    SetCommand::Mode { mode: s.clone() }
                } else {
                    SetCommand::Profile { name: s.clone() }
                });
            }
            name => {
                let parts: Vec<&str> = name.split('/').collect();
                let (["impedance", joint, _], true) = (
                    parts.as_slice(),
                    FIELDS.contains(&parts.get(2).copied().unwrap_or("")),
                ) else {
                    return Err(format!(
                        "no parameter {name}; use mode, profile or impedance/<RH|RK|RA|LH|LK|LA>/<k_low|k_high|f_cut>"
                    ));
                };
                if number(&p.value).is_none() {
                    return Err(format!("parameter {name} takes a number"));
                }
                if joints_done.contains(joint) {
                    continue;
                }
                joints_done.push(joint);
                let get = |f: &str| {
                    value_of(&format!("impedance/{joint}/{f}")).ok_or_else(|| {
                        format!("the current {f} of {joint} is unknown (impedance is not reporting); set all three of impedance/{joint}/…")
                    })
                };
                out.push(SetCommand::Impedance(ImpedanceSet {
                    joint: vec![joint.to_string()],
                    k_low: get("k_low")?,
                    k_high: get("k_high")?,
                    f_cut: get("f_cut")?,
                }));
            }
        }
    }
    Ok(out)
}

impl ParameterHandler for Params {
    fn get(
        &self,
        _client: AnyClient,
        names: Vec<String>,
        _request_id: Option<String>,
        responder: GetParametersResponder,
    ) {
        let all = self.current();
        responder.respond(
            all.into_iter()
                .filter(|p| names.is_empty() || names.contains(&p.name))
                .collect(),
        );
    }

    /// Validated and sent on a thread of its own (each command waits up to
    /// a second for its acknowledgement); the answer is the parameters as
    /// reported afterwards, and a status message with the CLI's line.
    fn set(
        &self,
        _client: AnyClient,
        parameters: Vec<Parameter>,
        _request_id: Option<String>,
        responder: SetParametersResponder,
    ) {
        let me = self.clone();
        let names: Vec<String> = parameters.iter().map(|p| p.name.clone()).collect();
        let _ = std::thread::Builder::new()
            .name("console-fox-set".into())
            .spawn(move || {
                let result = commands(&parameters, &me.current()).and_then(|cmds| {
                    cmds.iter()
                        .map(|c| ops::set_line(&me.app.config, c))
                        .collect::<Result<Vec<_>, _>>()
                });
                let status = match result {
                    Ok(lines) => FoxStatus::new(StatusLevel::Info, lines.join("; ")),
                    Err(e) => FoxStatus::new(StatusLevel::Error, e),
                };
                me.with_server(|h| h.publish_status(status));
                // The impedance reports its new target within a status period.
                std::thread::sleep(std::time::Duration::from_millis(250));
                let now: Vec<Parameter> = me
                    .current()
                    .into_iter()
                    .filter(|p| names.contains(&p.name))
                    .collect();
                me.with_server(|h| h.publish_parameter_values(now.clone()));
                responder.respond(now);
            });
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn current() -> Vec<Parameter> {
        vec![
            Parameter::float64("impedance/RH/k_low", 100.0),
            Parameter::float64("impedance/RH/k_high", 50.0),
            Parameter::float64("impedance/RH/f_cut", 1.0),
        ]
    }

    #[test]
    fn one_impedance_field_keeps_the_joints_other_two() {
        let c = commands(
            &[Parameter::float64("impedance/RH/k_low", 123.0)],
            &current(),
        )
        .unwrap();
        match &c[..] {
            [SetCommand::Impedance(s)] => {
                assert_eq!((s.k_low, s.k_high, s.f_cut), (123.0, 50.0, 1.0));
                assert_eq!(s.joint, vec!["RH".to_string()]);
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn unknown_or_mistyped_parameters_are_refused_in_one_line() {
        for (p, says) in [
            (Parameter::float64("impedance/XX", 1.0), "no parameter"),
            (Parameter::float64("speed", 1.0), "no parameter"),
            (
                Parameter::string("impedance/RH/k_low", "abc"),
                "takes a number",
            ),
            (Parameter::float64("mode", 1.0), "takes a string"),
            (Parameter::float64("impedance/LK/k_low", 1.0), "unknown"),
        ] {
            let e = commands(&[p], &current()).unwrap_err();
            assert!(e.contains(says) && !e.contains('\n'), "{e}");
        }
    }

    #[test]
    fn decimation_names_the_recorders_channels() {
        let mut c = tandem_config::ConsoleSection::default();
        c.foxglove_decimate.insert("imu_raw".into(), 4);
        let every = decimation(&c).unwrap();
        assert_eq!(every.iter().filter(|&&n| n == 4).count(), 1);
        c.foxglove_decimate.insert("nope".into(), 2);
        assert!(decimation(&c).unwrap_err().contains("use one of"));
    }
}
