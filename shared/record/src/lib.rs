//! Recordings as MCAP (<https://mcap.dev>): one channel per signal group,
//! JSON Schema + JSON messages so Foxglove and PlotJuggler open a file
//! without plug-ins, chunked and zstd-compressed, summary at the end.
//!
//! Joint arrays are JSON objects keyed by the device abbreviation
//! (`{"RH": .., "RK": .., .., "LA": ..}`), foot pairs `{"right": .., "left": ..}`;
//! SI units in every field name. Message log time = the sample's time, ns.
//!
//! One writer, [`McapWriter`], for both kinds of file: the lockstep
//! experiments' 100 Hz rows ([`SessionWriter`], [`CHANNELS`]) and the
//! recorder service's topics at their native rates ([`pipeline`]).
//! [`recording`] turns either into the analysis' [`Recording`].
//!
//! A file cut short (a crash before the summary) still reads up to its last
//! complete chunk: [`read`] reports it as truncated. `mcap recover IN -o OUT`
//! (the official mcap CLI) or `tandem record recover IN OUT` ([`recover`])
//! rewrites such a file with a summary.
use std::collections::BTreeMap;
use std::io::{Seek, Write};

use mcap::read::Options;
use mcap::records::{MessageHeader, Metadata, Record};
use mcap::{Compression, WriteOptions, Writer};
use serde_json::{Map, Value, json};
use tandem_contract::{Joint, JointArray};

pub mod pipeline;
mod signals;

pub use signals::{Recording, Row};

/// The channels of a session and the fields of each.
pub const CHANNELS: &[(&str, &[(&str, Kind)])] = &[
    (
        "state",
        &[
            ("theta_rad", Kind::Joints),
            ("omega_rad_s", Kind::Joints),
            ("tau_joint_nm", Kind::Joints),
            ("heel_pressure", Kind::Feet),
            ("toe_pressure", Kind::Feet),
            ("safe", Kind::Scalar),
        ],
    ),
    (
        "reference",
        &[
            ("theta_des_rad", Kind::Joints),
            ("gain", Kind::Scalar),
            ("source", Kind::Scalar),
            ("active", Kind::Scalar),
        ],
    ),
    (
        "torque",
        &[("theta_e_rad", Kind::Joints), ("tau_des_nm", Kind::Joints)],
    ),
    (
        "command",
        &[
            ("tau_interaction_nm", Kind::Joints),
            ("tau_gravity_nm", Kind::Joints),
            ("duty_pct", Kind::Joints),
            ("stance", Kind::Scalar),
        ],
    ),
    (
        "teacher",
        &[
            ("theta_rad", Kind::Joints),
            ("heel_strike", Kind::Scalar),
            ("foot_m", Kind::Feet),
            ("obstacle", Kind::Scalar),
            ("theta_true_rad", Kind::Joints),
            ("phase", Kind::Feet),
        ],
    ),
    (
        "student_truth",
        &[
            ("theta_rad", Kind::Joints),
            ("intended_rad", Kind::Joints),
            ("tau_cuff_nm", Kind::Joints),
            ("foot_m", Kind::Feet),
            ("phase", Kind::Feet),
            ("heel_strike", Kind::Scalar),
        ],
    ),
];

/// Shape of a field, and so its JSON Schema.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Kind {
    /// A number.
    Scalar,
    /// Six joints, contract order, as `{"RH": .., .., "LA": ..}`.
    Joints,
    /// `{"right": .., "left": ..}`.
    Feet,
    /// An array of numbers.
    Array,
    /// An array of arrays of numbers (e.g. a quaternion per IMU).
    Rows,
    /// A string.
    Text,
    /// CAN frames: an array of `{"id": .., "dlc": .., "data": [..]}`.
    Frames,
}

/// A channel table: topic and fields of each channel, in channel order.
pub type Channels = [(&'static str, &'static [(&'static str, Kind)])];

/// The JSON Schema of a channel's messages (encoding `jsonschema`).
pub fn schema(fields: &[(&str, Kind)]) -> Value {
    let num = json!({"type": "number"});
    let obj = |keys: &[&str]| {
        let props: Map<String, Value> = keys.iter().map(|k| (k.to_string(), num.clone())).collect();
        json!({"type": "object", "properties": props})
    };
    let joints: Vec<&str> = Joint::ALL.iter().map(|j| j.abbreviation()).collect();
    let props: Map<String, Value> = fields
        .iter()
        .map(|&(name, kind)| {
            let v = match kind {
                Kind::Scalar => num.clone(),
                Kind::Joints => obj(&joints),
                Kind::Feet => obj(&["right", "left"]),
                Kind::Array => json!({"type": "array", "items": num}),
                Kind::Rows => json!({"type": "array", "items": {"type": "array", "items": num}}),
                Kind::Text => json!({"type": "string"}),
                Kind::Frames => json!({"type": "array", "items": {"type": "object", "properties": {
                    "id": num, "dlc": num, "data": {"type": "array", "items": num}}}}),
            };
            (name.to_string(), v)
        })
        .collect();
    json!({"type": "object", "properties": props})
}

/// A joint array as the JSON object of [`Kind::Joints`].
pub fn joints(a: &JointArray) -> Value {
    Value::Object(
        Joint::ALL
            .iter()
            .map(|j| (j.abbreviation().to_string(), json!(a[j.index()])))
            .collect(),
    )
}

/// A `[right, left]` pair as the JSON object of [`Kind::Feet`].
pub fn feet(a: &[f64; 2]) -> Value {
    json!({"right": a[0], "left": a[1]})
}

/// A new MCAP file on `out` with tandem's options: zstd chunks, no
/// profile, `tandem-record` as the library. Shared by every writer so a
/// recovered file is written the same way as the original.
fn start<W: Write + Seek>(out: W) -> Result<Writer<W>, String> {
    WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .profile("")
        .library("tandem-record")
        .create(out)
        .map_err(|e| format!("cannot start the MCAP file: {e}"))
}

/// Refuses bytes that do not start with the MCAP magic, before a reader
/// gives a less telling error deep inside the file.
fn check_magic(bytes: &[u8]) -> Result<(), String> {
    if bytes.len() < 8 || &bytes[..8] != mcap::MAGIC {
        return Err("not an MCAP file (no MCAP magic at the start)".into());
    }
    Ok(())
}

/// The messages of a file; the end magic is not required, so a file cut
/// short still reads up to its damage.
fn message_stream(bytes: &[u8]) -> Result<mcap::MessageStream<'_>, String> {
    mcap::MessageStream::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| format!("cannot read the MCAP file: {e}"))
}

/// The records of a file in order, end magic not required (see [`message_stream`]).
fn record_reader(bytes: &[u8]) -> Result<mcap::read::LinearReader<'_>, String> {
    mcap::read::LinearReader::new_with_options(bytes, Options::IgnoreEndMagic.into())
        .map_err(|e| format!("cannot read the MCAP file: {e}"))
}

/// The one MCAP writer of tandem: a JSON Schema per channel (encoding
/// `jsonschema`), JSON messages (`json`), zstd chunks, summary on
/// [`McapWriter::finish`]. Used by the lockstep experiments
/// ([`SessionWriter`]) and the recorder service (`pipeline`).
pub struct McapWriter<W: Write + Seek> {
    w: Writer<W>,
    ids: Vec<u16>,
    seq: Vec<u32>,
    /// Messages written per channel.
    pub written: Vec<u64>,
}

impl<W: Write + Seek> McapWriter<W> {
    /// Starts the file with one schema and channel per entry of `channels`;
    /// `metadata` goes into a `tandem` metadata record.
    pub fn new(
        out: W,
        channels: &Channels,
        metadata: &BTreeMap<String, String>,
    ) -> Result<Self, String> {
        let mut w = start(out)?;
        let mut ids = Vec::new();
        for &(topic, fields) in channels {
            let s = serde_json::to_vec(&schema(fields)).expect("schema is JSON");
            let sid = w
                .add_schema(&format!("tandem.{topic}"), "jsonschema", &s)
                .map_err(|e| e.to_string())?;
            ids.push(
                w.add_channel(sid, topic, "json", &BTreeMap::new())
                    .map_err(|e| e.to_string())?,
            );
        }
        w.write_metadata(&Metadata {
            name: "tandem".into(),
            metadata: metadata.clone(),
        })
        .map_err(|e| e.to_string())?;
        let n = ids.len();
        Ok(McapWriter {
            w,
            ids,
            seq: vec![0; n],
            written: vec![0; n],
        })
    }

    /// One message on channel `channel` (index into the table), log time
    /// `log_ns` and publish time `publish_ns`, ns.
    pub fn write(
        &mut self,
        channel: usize,
        log_ns: u64,
        publish_ns: u64,
        msg: &Value,
    ) -> Result<(), String> {
        let data = serde_json::to_vec(msg).expect("message is JSON");
        self.w
            .write_to_known_channel(
                &MessageHeader {
                    channel_id: self.ids[channel],
                    sequence: self.seq[channel],
                    log_time: log_ns,
                    publish_time: publish_ns,
                },
                &data,
            )
            .map_err(|e| e.to_string())?;
        self.seq[channel] = self.seq[channel].wrapping_add(1);
        self.written[channel] += 1;
        Ok(())
    }

    /// A metadata record (e.g. the recorder's drop counts at the end).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: &BTreeMap<String, String>,
    ) -> Result<(), String> {
        self.w
            .write_metadata(&Metadata {
                name: name.into(),
                metadata: metadata.clone(),
            })
            .map_err(|e| e.to_string())
    }

    /// Closes the open chunk and flushes it to the output, so a crash
    /// after this loses nothing written before it.
    pub fn flush(&mut self) -> Result<(), String> {
        self.w.flush().map_err(|e| e.to_string())
    }

    /// Writes the summary and hands back the output.
    pub fn finish(mut self) -> Result<W, String> {
        self.w.finish().map_err(|e| e.to_string())?;
        Ok(self.w.into_inner())
    }
}

/// Writes a lockstep run's rows as a session recording ([`CHANNELS`]).
pub struct SessionWriter<W: Write + Seek> {
    w: McapWriter<W>,
}

impl<W: Write + Seek> SessionWriter<W> {
    /// Starts the file; `metadata` (e.g. experiment, speed, body mass) goes
    /// into a `tandem` metadata record.
    pub fn new(out: W, metadata: &BTreeMap<String, String>) -> Result<Self, String> {
        Ok(SessionWriter {
            w: McapWriter::new(out, CHANNELS, metadata)?,
        })
    }

    /// One 100 Hz row: one message per channel.
    pub fn write(&mut self, r: &Row) -> Result<(), String> {
        let msgs = [
            json!({"theta_rad": joints(&r.theta_act_rad), "omega_rad_s": joints(&r.omega_rad_s),
                   "tau_joint_nm": joints(&r.tau_joint_nm), "heel_pressure": feet(&r.heel),
                   "toe_pressure": feet(&r.toe), "safe": r.safe}),
            json!({"theta_des_rad": joints(&r.theta_des_rad), "gain": r.gain,
                   "source": r.source, "active": r.active}),
            json!({"theta_e_rad": joints(&r.theta_e_rad), "tau_des_nm": joints(&r.tau_des_nm)}),
            json!({"tau_interaction_nm": joints(&r.tau_interaction_nm),
                   "tau_gravity_nm": joints(&r.tau_gravity_nm), "duty_pct": joints(&r.duty_pct),
                   "stance": r.stance}),
            json!({"theta_rad": joints(&r.teacher_imu_rad), "heel_strike": r.teacher_heel_strike,
                   "foot_m": feet(&r.teacher_foot_m), "obstacle": r.teacher_obstacle,
                   "theta_true_rad": joints(&r.teacher_true_rad), "phase": feet(&r.teacher_phase)}),
            json!({"theta_rad": joints(&r.student_rad), "intended_rad": joints(&r.student_intended_rad),
                   "tau_cuff_nm": joints(&r.tau_cuff_nm), "foot_m": feet(&r.student_foot_m),
                   "phase": feet(&r.student_phase), "heel_strike": r.student_heel_strike}),
        ];
        let t_ns = (r.t_s * 1e9).round() as u64;
        for (i, m) in msgs.iter().enumerate() {
            self.w.write(i, t_ns, t_ns, m)?;
        }
        Ok(())
    }

    /// Writes the summary and hands back the output.
    pub fn finish(self) -> Result<W, String> {
        self.w.finish()
    }
}

/// A file read back: messages per topic, the metadata, and what went wrong.
#[derive(Debug, Default)]
pub struct Decoded {
    /// topic → (log time ns, message).
    pub topics: BTreeMap<String, Vec<(u64, Value)>>,
    pub metadata: BTreeMap<String, String>,
    /// Set when the file ended early or a record was damaged; says where.
    pub truncated: Option<String>,
}

/// Reads every JSON message of an MCAP file, as far as it is intact.
pub fn read(bytes: &[u8]) -> Result<Decoded, String> {
    let mut d = Decoded::default();
    check_magic(bytes)?;
    let stream = message_stream(bytes)?;
    let mut n = 0usize;
    for m in stream {
        match m {
            Ok(m) => {
                n += 1;
                if m.channel.message_encoding != "json" {
                    continue;
                }
                if let Ok(v) = serde_json::from_slice::<Value>(&m.data) {
                    d.topics
                        .entry(m.channel.topic.clone())
                        .or_default()
                        .push((m.log_time, v));
                }
            }
            Err(e) => {
                d.truncated = Some(format!(
                    "the file is damaged or cut short after {n} messages ({e})"
                ));
                break;
            }
        }
    }
    if d.truncated.is_none() && mcap::read::footer(bytes).is_err() {
        d.truncated = Some(format!(
            "the file has no footer (cut short after {n} messages)"
        ));
    }
    let records = record_reader(bytes)?;
    for rec in records {
        match rec {
            Ok(Record::Metadata(m)) if m.name == "tandem" => d.metadata = m.metadata,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    Ok(d)
}

/// What [`recover`] saved.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Recovered {
    /// Messages copied into the new file.
    pub messages: u64,
    /// Channels that had at least one message.
    pub channels: usize,
    /// Why reading stopped before the end, when it did.
    pub stopped: Option<String>,
}

/// Rewrites a file cut short (a crash before its summary) as a valid MCAP
/// file with a summary: every message of every complete chunk, with its
/// schema, channel and times, and every metadata record read before the
/// damage. A `recovered` metadata record says how many messages were saved.
pub fn recover<W: Write + Seek>(bytes: &[u8], out: W) -> Result<(W, Recovered), String> {
    check_magic(bytes)?;
    let mut w = start(out)?;
    let records = record_reader(bytes)?;
    for rec in records {
        match rec {
            Ok(Record::Metadata(m)) => w.write_metadata(&m).map_err(|e| e.to_string())?,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    let stream = message_stream(bytes)?;
    let mut ids: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0u64;
    let mut stopped = None;
    for m in stream {
        let m = match m {
            Ok(m) => m,
            Err(e) => {
                stopped = Some(format!(
                    "damaged or cut short after {messages} messages ({e})"
                ));
                break;
            }
        };
        let id = match ids.get(&m.channel.id) {
            Some(id) => *id,
            None => {
                let sid = match &m.channel.schema {
                    Some(s) => w
                        .add_schema(&s.name, &s.encoding, &s.data)
                        .map_err(|e| e.to_string())?,
                    None => 0,
                };
                let id = w
                    .add_channel(
                        sid,
                        &m.channel.topic,
                        &m.channel.message_encoding,
                        &m.channel.metadata,
                    )
                    .map_err(|e| e.to_string())?;
                ids.insert(m.channel.id, id);
                id
            }
        };
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: id,
                sequence: m.sequence,
                log_time: m.log_time,
                publish_time: m.publish_time,
            },
            &m.data,
        )
        .map_err(|e| e.to_string())?;
        messages += 1;
    }
    w.write_metadata(&Metadata {
        name: "recovered".into(),
        metadata: BTreeMap::from([
            ("messages".to_string(), messages.to_string()),
            (
                "stopped".to_string(),
                stopped.clone().unwrap_or_else(|| "at the end".into()),
            ),
        ]),
    })
    .map_err(|e| e.to_string())?;
    w.finish().map_err(|e| e.to_string())?;
    Ok((
        w.into_inner(),
        Recovered {
            messages,
            channels: ids.len(),
            stopped,
        },
    ))
}

fn get_joints(v: &Value, field: &str) -> Option<JointArray> {
    let o = v.get(field)?;
    let mut a = [0.0; 6];
    for j in Joint::ALL {
        a[j.index()] = o.get(j.abbreviation())?.as_f64()?;
    }
    Some(a)
}

fn get_feet(v: &Value, field: &str) -> Option<[f64; 2]> {
    let o = v.get(field)?;
    Some([o.get("right")?.as_f64()?, o.get("left")?.as_f64()?])
}

fn get_u8(v: &Value, field: &str) -> Option<u8> {
    v.get(field)?.as_u64().map(|x| x as u8)
}

/// Age beyond which a held message is counted as stale, ns (noted, still
/// used: the 100 Hz analysis has no better value for that sample).
pub const HOLD_NS: u64 = 50_000_000;

/// For each of `times`, the message at that time, else the latest earlier
/// one (zero-order hold: a topic of another rate, like the 200 Hz teacher,
/// or a cycle whose sample the recorder lost); `None` before the first.
/// Also returns how many samples held a message older than [`HOLD_NS`].
fn hold<'a>(msgs: &'a [(u64, Value)], times: &[u64]) -> (Vec<Option<&'a Value>>, usize) {
    let mut sorted: Vec<&(u64, Value)> = msgs.iter().collect();
    sorted.sort_by_key(|(t, _)| *t);
    let mut k = 0;
    let mut stale = 0;
    let v = times
        .iter()
        .map(|&t| {
            while k + 1 < sorted.len() && sorted[k + 1].0 <= t {
                k += 1;
            }
            let m = sorted.get(k).filter(|(tm, _)| *tm <= t)?;
            if t - m.0 > HOLD_NS {
                stale += 1;
            }
            Some(&m.1)
        })
        .collect();
    (v, stale)
}

/// The analysis' view of a decoded session; `notes` names every channel or
/// field that was absent. Samples are aligned on the `state` channel's
/// times (the 100 Hz cycle), other channels by [`hold`]; a field is present
/// only if every sample has it.
pub fn recording(d: &Decoded) -> (Recording, Vec<String>) {
    let mut notes = Vec::new();
    let mut rec = Recording::default();
    let Some(state) = d.topics.get("state") else {
        notes.push("channel `state` is missing (joint angles, torques, foot pressure)".into());
        return (rec, notes);
    };
    // A recorder starts before the services: the `state` samples before
    // every other channel's first message are left out, so the channels
    // that started late still cover every sample that remains.
    let start = ["command", "torque", "teacher", "student_truth"]
        .iter()
        .filter_map(|c| d.topics.get(*c)?.iter().map(|(t, _)| *t).min())
        .max()
        .unwrap_or(0);
    let state: Vec<&(u64, Value)> = state.iter().filter(|(t, _)| *t >= start).collect();
    let skipped = d.topics["state"].len() - state.len();
    if skipped > 0 {
        notes.push(format!(
            "the first {skipped} samples of `state` came before every other channel had one; left out"
        ));
    }
    rec.t_s = state.iter().map(|(t, _)| *t as f64 * 1e-9).collect();
    let times: Vec<u64> = state.iter().map(|(t, _)| *t).collect();
    let n = times.len();
    let aligned = |topic: &str, notes: &mut Vec<String>| -> Option<Vec<&Value>> {
        let Some(msgs) = d.topics.get(topic) else {
            notes.push(format!("channel `{topic}` is missing"));
            return None;
        };
        let (v, stale) = hold(msgs, &times);
        if stale > 0 {
            notes.push(format!(
                "channel `{topic}`: {stale} of the {n} samples of `state` took a message more than {} ms older (the publisher or the recorder lagged)",
                HOLD_NS / 1_000_000
            ));
        }
        let have = v.iter().filter(|m| m.is_some()).count();
        if have < n {
            notes.push(format!(
                "channel `{topic}` has {have} of the {n} samples of `state`; its fields are left out"
            ));
            return None;
        }
        Some(v.into_iter().flatten().collect())
    };
    fn field<T>(
        msgs: &Option<Vec<&Value>>,
        topic: &str,
        name: &str,
        get: fn(&Value, &str) -> Option<T>,
        notes: &mut Vec<String>,
    ) -> Option<Vec<T>> {
        let msgs = msgs.as_ref()?;
        let v: Option<Vec<T>> = msgs.iter().map(|m| get(m, name)).collect();
        if v.is_none() {
            notes.push(format!("field `{topic}.{name}` is missing or not a number"));
        }
        v
    }
    let st = Some(state.iter().map(|(_, v)| v).collect::<Vec<_>>());
    rec.theta_act_rad = field(&st, "state", "theta_rad", get_joints, &mut notes);
    rec.tau_joint_nm = field(&st, "state", "tau_joint_nm", get_joints, &mut notes);
    rec.heel = field(&st, "state", "heel_pressure", get_feet, &mut notes);
    let cmd = aligned("command", &mut notes);
    rec.tau_gravity_nm = field(&cmd, "command", "tau_gravity_nm", get_joints, &mut notes);
    rec.tau_interaction_nm = field(
        &cmd,
        "command",
        "tau_interaction_nm",
        get_joints,
        &mut notes,
    );
    let tq = aligned("torque", &mut notes);
    rec.tau_des_nm = field(&tq, "torque", "tau_des_nm", get_joints, &mut notes);
    rec.theta_e_rad = field(&tq, "torque", "theta_e_rad", get_joints, &mut notes);
    let te = aligned("teacher", &mut notes);
    rec.teacher_rad = field(&te, "teacher", "theta_rad", get_joints, &mut notes);
    rec.teacher_heel_strike = field(&te, "teacher", "heel_strike", get_u8, &mut notes);
    rec.teacher_foot_m = field(&te, "teacher", "foot_m", get_feet, &mut notes);
    rec.teacher_obstacle = field(&te, "teacher", "obstacle", get_u8, &mut notes);
    let tr = aligned("student_truth", &mut notes);
    rec.student_foot_m = field(&tr, "student_truth", "foot_m", get_feet, &mut notes);
    (rec, notes)
}

#[cfg(test)]
mod tests;
