//! `tandem-can-inject`: puts frames on a real SocketCAN interface from a raw
//! socket, for the kernel-level test in a VM (scripts/vm-can-test.sh).
//!
//! ```text
//! tandem-can-inject loopback IFACE [--frames N]
//!     sends N frames from one raw socket and checks that a second socket on
//!     the same interface receives each one, in order and intact
//! tandem-can-inject malformed IFACE [--ids 50,52,...] [--flood N]
//!     frames the Exo-H3 protocol forbids, aimed at the telemetry IDs can-io
//!     reads on IFACE: wrong DLC, unknown IDs, remote and extended frames,
//!     impossible values (int16 extremes on velocity and torque frames,
//!     exo-state and pressure bytes), then a flood; joint angles are left to
//!     `angles`, whose answer differs
//! tandem-can-inject angles IFACE [--ids 50] [--repeat N]
//!     N joint-angle frames of int16 extremes (±3276.8°), each closed by a
//!     frame 59 so the set carries it, 1 ms apart: a reading no joint can
//!     have, which can-io must answer with the safe state or ignore
//! tandem-can-inject sniff IFACE [--ms T]
//!     listens for T ms and counts what crossed the interface: telemetry
//!     (MC → PC, IDs 50–59) and commands (PC → MC, IDs 70–85)
//! ```
//!
//! Each phase prints one line `INJECT <phase> <frames sent>` on stdout; a
//! failure is one line on stderr naming the interface and the fix, exit 1.
//! Frame IDs and payloads are the device's own units (docs/exo-h3.md): the
//! telemetry frames carry 3 × int16 LE tenths of a degree, degree/s or Nm.
use std::process::ExitCode;
use std::time::{Duration, Instant};

use socketcan::{
    CanDataFrame, CanFrame, CanRemoteFrame, EmbeddedFrame, ExtendedId, Frame, Socket,
    SocketOptions, StandardId,
};

/// The high-resolution telemetry IDs (docs/exo-h3.md: 50–57 leg values, 58
/// foot/battery, 59 exo state, the last of a set).
const TELEMETRY_IDS: [u16; 10] = [50, 51, 52, 53, 54, 55, 56, 57, 58, 59];
/// Frame 59, exo state: the last frame of a telemetry set.
const ID_STATUS: u16 = 59;
/// Frames 50 / 51: right / left joint angles.
const ANGLE_IDS: [u16; 2] = [50, 51];
/// Frame 58: foot pressure bytes and battery.
const ID_FOOT: u16 = 58;
/// The payload length every telemetry frame has.
const TELEMETRY_DLC: usize = 6;
/// IDs that are not high-resolution telemetry: 0, just past the set, the
/// configuration response (100), low-resolution angles (110), the highest
/// standard ID.
const UNKNOWN_IDS: [u16; 5] = [0, 60, 100, 110, 0x7FF];
/// Default number of frames of the flood.
const DEFAULT_FLOOD: usize = 10_000;
/// How long a send may wait for room in the interface's queue before the
/// injector gives up (vcan delivers at once; a full queue means receivers
/// are not reading, which is the flood's point, not a reason to stall).
const SEND_RETRY_FOR: Duration = Duration::from_secs(2);

/// PC → MC command IDs (docs/exo-h3.md: 70 joint control … 85 communication mode).
const COMMAND_IDS: std::ops::RangeInclusive<u32> = 70..=85;

fn usage() -> String {
    "usage: tandem-can-inject loopback IFACE [--frames N] | malformed IFACE [--ids 50,52,...] [--flood N] | angles IFACE [--ids 50] [--repeat N] | sniff IFACE [--ms T]".into()
}

fn open(iface: &str) -> Result<socketcan::CanSocket, String> {
    socketcan::CanSocket::open(iface).map_err(|e| {
        format!(
            "cannot open CAN interface {iface} ({e}); create it: ip link add dev {iface} type vcan; ip link set {iface} up"
        )
    })
}

fn std_id(id: u16) -> Result<StandardId, String> {
    StandardId::new(id)
        .ok_or_else(|| format!("CAN id {id} is not an 11-bit standard id; use 0..=2047"))
}

fn data(id: u16, payload: &[u8]) -> Result<CanFrame, String> {
    CanDataFrame::new(std_id(id)?, payload)
        .map(CanFrame::from)
        .ok_or_else(|| {
            format!(
                "a classic CAN frame carries at most 8 bytes, not {}",
                payload.len()
            )
        })
}

/// Sends one frame; a full queue (ENOBUFS / EAGAIN) is retried briefly.
fn send(sock: &socketcan::CanSocket, iface: &str, f: &CanFrame) -> Result<(), String> {
    let until = Instant::now() + SEND_RETRY_FOR;
    loop {
        match sock.write_frame(f) {
            Ok(()) => return Ok(()),
            Err(e)
                if matches!(e.raw_os_error(), Some(libc::ENOBUFS) | Some(libc::EAGAIN))
                    && Instant::now() < until =>
            {
                std::thread::sleep(Duration::from_micros(200));
            }
            Err(e) => {
                return Err(format!(
                    "sending on {iface} failed ({e}); is it up? ip link set {iface} up"
                ));
            }
        }
    }
}

/// Three int16 LE values, the layout of frames 50–57.
fn leg_values(v: [i16; 3]) -> [u8; 6] {
    let mut p = [0u8; 6];
    for (k, x) in v.iter().enumerate() {
        p[2 * k..2 * k + 2].copy_from_slice(&x.to_le_bytes());
    }
    p
}

/// The loopback payload of frame `k`: its index, so order and content are checked.
fn loopback_payload(k: usize) -> [u8; 8] {
    (k as u64).to_le_bytes()
}

fn loopback(iface: &str, frames: usize) -> Result<(), String> {
    let tx = open(iface)?;
    let rx = open(iface)?;
    // An ID the Exo-H3 does not use, so nothing else on the bus is disturbed.
    let id = 0x123;
    rx.set_filters(&[socketcan::CanFilter::new(id, 0x7FF)])
        .map_err(|e| format!("setting a receive filter on {iface} failed ({e})"))?;
    let mut received = 0usize;
    for k in 0..frames {
        send(&tx, iface, &data(id as u16, &loopback_payload(k))?)?;
        // Read back right away: the receive buffer never has to hold them all.
        match rx.read_frame_timeout(Duration::from_secs(1)) {
            Ok(f) if f.raw_id() == id && f.data() == loopback_payload(k) => received += 1,
            Ok(f) => {
                return Err(format!(
                    "{iface}: frame {k} came back as id {} data {:02x?}; the kernel's CAN layer corrupted or reordered it",
                    f.raw_id(),
                    f.data()
                ));
            }
            Err(e) => {
                return Err(format!(
                    "{iface}: frame {k} was sent but not received within 1 s ({e}); is the vcan module loaded?"
                ));
            }
        }
    }
    println!("INJECT loopback_sent {frames}");
    println!("INJECT loopback_received {received}");
    Ok(())
}

fn malformed(iface: &str, ids: &[u16], flood: usize) -> Result<(), String> {
    let sock = open(iface)?;
    let mut n = 0usize;
    let mut put = |f: CanFrame| -> Result<(), String> {
        n += 1;
        send(&sock, iface, &f)
    };

    // Wrong DLC on each telemetry ID: every length but the right one.
    let mut phase = 0;
    for &id in ids {
        for len in (0..=8).filter(|&l| l != TELEMETRY_DLC) {
            put(data(id, &[0x5A; 8][..len])?)?;
            phase += 1;
        }
    }
    println!("INJECT wrong_dlc {phase}");

    // IDs outside the telemetry set.
    for &id in &UNKNOWN_IDS {
        put(data(id, &[0; TELEMETRY_DLC])?)?;
    }
    println!("INJECT unknown_id {}", UNKNOWN_IDS.len());

    // A remote request and a 29-bit frame that carry a telemetry ID's
    // number: a reader that ignores the RTR / EFF flags would take them for
    // telemetry.
    let mut phase = 0;
    for &id in ids {
        let rtr = CanRemoteFrame::new_remote(std_id(id)?, TELEMETRY_DLC)
            .ok_or_else(|| format!("cannot build a remote frame for id {id}"))?;
        put(CanFrame::from(rtr))?;
        let ext = ExtendedId::new(u32::from(id))
            .ok_or_else(|| format!("cannot build an extended id {id}"))?;
        let eff = CanDataFrame::new(ext, &leg_values([i16::MAX; 3]))
            .ok_or_else(|| format!("cannot build an extended frame for id {id}"))?;
        put(CanFrame::from(eff))?;
        phase += 2;
    }
    println!("INJECT rtr_and_extended {phase}");

    // Right DLC, impossible values: int16 extremes (±3276.8 units) on the
    // leg frames, all-ones pressure and battery bytes, exo-state bytes the
    // device never reports.
    let mut phase = 0;
    for &id in ids {
        let payloads: Vec<[u8; 6]> = match id {
            ID_STATUS => vec![[0xFF, 0xFF, 0, 0, 0, 0], [200, 0, 0, 0, 0, 0]],
            ID_FOOT => vec![[0xFF; 6]],
            _ if ANGLE_IDS.contains(&id) => vec![],
            _ => vec![
                leg_values([i16::MIN; 3]),
                leg_values([i16::MAX; 3]),
                leg_values([i16::MIN, i16::MAX, i16::MIN]),
            ],
        };
        for p in payloads {
            put(data(id, &p)?)?;
            phase += 1;
        }
    }
    println!("INJECT impossible_values {phase}");

    // The flood: the malformed kinds above in turn, as fast as the socket
    // takes them, far more than a 1 kHz loop drains per tick.
    let kinds = ids.len().max(1);
    for k in 0..flood {
        let id = ids.get(k % kinds).copied().unwrap_or(UNKNOWN_IDS[1]);
        let f = match k % 3 {
            0 => data(id, &[0xA5; 3])?,
            1 => data(UNKNOWN_IDS[k % UNKNOWN_IDS.len()], &[0; 8])?,
            _ => data(id, &[0xA5; 8])?,
        };
        put(f)?;
    }
    println!("INJECT flood {flood}");
    println!("INJECT total {n}");
    Ok(())
}

/// Frames seen on a bus, by direction of the Exo-H3 protocol.
#[derive(Debug, Default, PartialEq, Eq)]
struct Sniffed {
    telemetry: u64,
    commands: u64,
    other: u64,
}

impl Sniffed {
    fn count(&mut self, f: &CanFrame) {
        let id = f.raw_id();
        let standard_data = !f.is_extended() && !f.is_remote_frame();
        if standard_data && TELEMETRY_IDS.iter().any(|&t| u32::from(t) == id) {
            self.telemetry += 1;
        } else if standard_data && COMMAND_IDS.contains(&id) {
            self.commands += 1;
        } else {
            self.other += 1;
        }
    }
}

fn sniff(iface: &str, ms: u64) -> Result<(), String> {
    let sock = open(iface)?;
    let until = Instant::now() + Duration::from_millis(ms);
    let mut seen = Sniffed::default();
    while let Some(left) = until.checked_duration_since(Instant::now()) {
        match sock.read_frame_timeout(left.max(Duration::from_millis(1))) {
            Ok(f) => seen.count(&f),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) => {}
            Err(e) => {
                return Err(format!(
                    "reading {iface} failed ({e}); is it up? ip link set {iface} up"
                ));
            }
        }
    }
    println!("INJECT sniff_telemetry {}", seen.telemetry);
    println!("INJECT sniff_commands {}", seen.commands);
    println!("INJECT sniff_other {}", seen.other);
    Ok(())
}

fn angles(iface: &str, ids: &[u16], repeat: usize) -> Result<(), String> {
    let sock = open(iface)?;
    let mut n = 0usize;
    for k in 0..repeat {
        for &id in ids.iter().filter(|id| ANGLE_IDS.contains(id)) {
            let v = if k % 2 == 0 { i16::MIN } else { i16::MAX };
            send(&sock, iface, &data(id, &leg_values([v; 3]))?)?;
            // Exo state 0 (standing): only the angles are impossible.
            send(&sock, iface, &data(ID_STATUS, &[0; TELEMETRY_DLC])?)?;
            n += 2;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    println!("INJECT angles {n}");
    Ok(())
}

fn parse_ids(s: &str) -> Result<Vec<u16>, String> {
    s.split(',')
        .map(|x| {
            x.trim()
                .parse::<u16>()
                .map_err(|_| format!("--ids takes CAN ids like 50,52,54, not `{x}`"))
        })
        .collect()
}

fn run(args: &[String]) -> Result<(), String> {
    let (Some(cmd), Some(iface)) = (args.first(), args.get(1)) else {
        return Err(usage());
    };
    let mut frames = 1000usize;
    let mut ms = 1000u64;
    let mut repeat = 100usize;
    let mut flood = DEFAULT_FLOOD;
    let mut ids = TELEMETRY_IDS.to_vec();
    let mut rest = args[2..].iter();
    while let Some(flag) = rest.next() {
        let value = rest
            .next()
            .ok_or_else(|| format!("{flag} needs a value; {}", usage()))?;
        let count = || {
            value
                .parse::<usize>()
                .map_err(|_| format!("{flag} takes a frame count, not `{value}`"))
        };
        match flag.as_str() {
            "--frames" => frames = count()?,
            "--flood" => flood = count()?,
            "--ids" => ids = parse_ids(value)?,
            "--ms" => ms = count()? as u64,
            "--repeat" => repeat = count()?,
            _ => return Err(format!("unknown option {flag}; {}", usage())),
        }
    }
    match cmd.as_str() {
        "loopback" => loopback(iface, frames),
        "malformed" => malformed(iface, &ids, flood),
        "sniff" => sniff(iface, ms),
        "angles" => angles(iface, &ids, repeat),
        _ => Err(usage()),
    }
}

fn main() -> ExitCode {
    let args: Vec<String> = std::env::args().skip(1).collect();
    match run(&args) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn leg_values_are_little_endian_int16() {
        let p = leg_values([1, -2, i16::MIN]);
        assert_eq!(i16::from_le_bytes([p[0], p[1]]), 1);
        assert_eq!(i16::from_le_bytes([p[2], p[3]]), -2);
        assert_eq!(i16::from_le_bytes([p[4], p[5]]), i16::MIN);
    }

    #[test]
    fn sniff_sorts_frames_by_direction() {
        let mut s = Sniffed::default();
        for id in [50, 59, 83, 84, 71, 0x123] {
            s.count(&data(id, &[0; 6]).unwrap());
        }
        // A 29-bit frame or a remote request with a telemetry number is neither.
        s.count(&CanFrame::from(
            CanDataFrame::new(ExtendedId::new(50).unwrap(), &[0; 6]).unwrap(),
        ));
        s.count(&CanFrame::from(
            CanRemoteFrame::new_remote(StandardId::new(50).unwrap(), 6).unwrap(),
        ));
        assert_eq!(
            s,
            Sniffed {
                telemetry: 2,
                commands: 3,
                other: 3
            }
        );
    }

    #[test]
    fn ids_parse_and_refuse_garbage() {
        assert_eq!(parse_ids("50, 52,59").unwrap(), vec![50, 52, 59]);
        assert!(parse_ids("50,x").unwrap_err().contains("`x`"));
    }

    #[test]
    fn bad_arguments_are_one_line_errors() {
        let a = |v: &[&str]| run(&v.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert!(a(&[]).unwrap_err().starts_with("usage:"));
        assert!(
            a(&["loopback", "vcan0", "--frames"])
                .unwrap_err()
                .contains("needs a value")
        );
        assert!(
            a(&["malformed", "vcan0", "--flood", "many"])
                .unwrap_err()
                .contains("`many`")
        );
        assert!(a(&["frob", "vcan0"]).unwrap_err().starts_with("usage:"));
    }

    #[test]
    fn a_missing_interface_names_itself_and_the_fix() {
        let e = run(&["loopback".into(), "tdmnoif0".into()]).unwrap_err();
        assert!(e.contains("tdmnoif0") && e.contains("ip link add"), "{e}");
    }
}
