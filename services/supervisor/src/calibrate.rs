//! `tandem calibrate`: imu-ingest's standing calibration, again, on the live
//! stream (docs/imu-network.md, "Calibration on demand").
//!
//! The command `Calibrate` goes to imu-ingest like every operator command
//! ([`crate::ops::send`]); once it is acknowledged, the collection runs
//! (the teacher stands still, upright with feet flat; the teacher is invalid
//! and the exoskeleton transparent meanwhile) and this command watches
//! imu-ingest's status until the collection is accepted or refused. It
//! prints the new offsets, or the refusal and what to do about it, and
//! whether the calibration accepted before stays in use.
use std::time::{Duration, Instant};

use tandem_config::Config;
use tandem_contract::Joint;
use tandem_contract::codes::{CalibrationPhase, CommandKind, ServiceId};
use tandem_contract::sample::{Status, StatusDetail};
use tandem_contract::topic;
use tandem_control::imu::CalibrationError;

use crate::ops::{Wait, command, next_of, open, refusal, send};

/// Time allowed beyond the collection's own length (samples / rate).
pub const MARGIN: Duration = Duration::from_secs(3);

/// Offsets, degrees, one per joint: `RH +1.2°, RK −0.4°, …`.
pub fn offsets_text(d: &StatusDetail) -> String {
    Joint::ALL
        .iter()
        .map(|j| {
            format!(
                "{} {:+.1}°",
                j.abbreviation(),
                (d.calibration_offset_rad[j.index()] as f64).to_degrees()
            )
        })
        .collect::<Vec<_>>()
        .join(", ")
}

/// The last refusal named in `d`, if any.
pub fn last_refusal(d: &StatusDetail) -> Option<CalibrationError> {
    CalibrationError::from_wire(
        d.calibration_refusal,
        d.calibration_refusal_joint,
        d.calibration_refusal_rad[0],
        d.calibration_refusal_rad[1],
    )
}

/// imu-ingest's detail in `tandem status`.
pub fn detail_line(d: &StatusDetail) -> String {
    let counts = format!(
        "{} accepted, {} refused",
        d.calibrations_accepted, d.calibrations_refused
    );
    match CalibrationPhase::from_u8(d.calibration_phase) {
        Some(CalibrationPhase::Done) => {
            format!("calibrated ({counts}); offsets {}", offsets_text(d))
        }
        Some(p @ (CalibrationPhase::Collecting | CalibrationPhase::Recollecting)) => format!(
            "calibration {}: {}/{} standing samples ({counts})",
            p.name(),
            d.calibration_collected,
            d.calibration_needed
        ),
        Some(CalibrationPhase::Refused) => format!(
            "calibration refused ({counts}): {}",
            last_refusal(d).map_or_else(|| "-".into(), |e| e.to_string())
        ),
        None => "calibration state unknown to this build".into(),
    }
}

/// What one status says of the collection started when imu-ingest had
/// accepted `accepted` and refused `refused` calibrations.
#[derive(Debug, Clone, PartialEq)]
pub enum Outcome {
    /// Still collecting.
    Pending,
    /// Accepted: the line to print.
    Accepted(String),
    /// Refused: the line to print (an error).
    Refused(String),
}

/// Judges `s` (imu-ingest's status) against the counts before the command.
pub fn outcome(s: &Status, accepted: u32, refused: u32, started: Instant) -> Outcome {
    let d = &s.detail;
    if d.calibrations_accepted > accepted {
        return Outcome::Accepted(format!(
            "imu-ingest: calibrated from {} standing samples, {:.2} s after the command: offsets {} (the teacher's standing posture now reads 0)",
            d.calibration_needed,
            started.elapsed().as_secs_f64(),
            offsets_text(d)
        ));
    }
    if d.calibrations_refused > refused {
        let why = last_refusal(d).map_or_else(
            || "the refusal is not one this build knows".to_string(),
            |e| e.to_string(),
        );
        let then = if d.calibration_phase == CalibrationPhase::Done.code() {
            format!(
                "the calibration accepted before stays in use (offsets {})",
                offsets_text(d)
            )
        } else {
            "no calibration is in use: the teacher stays invalid (the exoskeleton transparent) until one is accepted".to_string()
        };
        return Outcome::Refused(format!("calibrate: refused: {why}; {then}"));
    }
    Outcome::Pending
}

/// `tandem calibrate`.
pub fn run(config: &Config) -> Result<(), String> {
    let ipc = open("calibrate")?;
    let sub = ipc
        .subscriber::<Status>(&topic::STATUS)
        .map_err(|e| e.to_string())?;
    let c = command(CommandKind::Calibrate, 0);
    let started = Instant::now();
    let a = send(c, ServiceId::ImuIngest, Wait::Ack).map_err(|e| format!("calibrate: {e}"))?;
    if let Some(r) = refusal(&c, ServiceId::ImuIngest, &a.ack) {
        return Err(format!("calibrate: {r}"));
    }
    // The counts before the collection: from the status before the command
    // (a collection of this command cannot have ended before it).
    let base = a.before.as_ref().unwrap_or(&a.after).detail;
    let (accepted, refused) = (base.calibrations_accepted, base.calibrations_refused);
    let acked_at = a.after.header.cycle_start_ns;
    if let o @ (Outcome::Accepted(_) | Outcome::Refused(_)) =
        outcome(&a.after, accepted, refused, started)
    {
        return finish(o);
    }
    let needed = a.after.detail.calibration_needed.max(1) as f64;
    let budget = Duration::from_secs_f64(needed / config.imu.rate_hz) + MARGIN;
    eprintln!(
        "imu-ingest: collecting {needed} standing samples: keep the teacher still, upright with feet flat (the exoskeleton is transparent meanwhile)"
    );
    let until = started + budget;
    let mut last = a.after;
    while let Some(s) = next_of(&sub, ServiceId::ImuIngest, until) {
        if s.header.cycle_start_ns < acked_at {
            continue;
        }
        last = s;
        match outcome(&s, accepted, refused, started) {
            Outcome::Pending => {}
            o => return finish(o),
        }
    }
    Err(format!(
        "calibrate: no result within {:.1} s: imu-ingest has {} of {} standing samples with all six IMUs ({}) — keep the teacher still with all six sensors delivering (`tandem status`), then calibrate again",
        budget.as_secs_f64(),
        last.detail.calibration_collected,
        last.detail.calibration_needed,
        CalibrationPhase::from_u8(last.detail.calibration_phase).map_or("?", |p| p.name())
    ))
}

fn finish(o: Outcome) -> Result<(), String> {
    match o {
        Outcome::Accepted(line) => {
            println!("{line}");
            Ok(())
        }
        Outcome::Refused(line) => Err(line),
        Outcome::Pending => unreachable!("judged before"),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tandem_contract::codes::{CalibrationRefusal, ServiceState};

    fn ingest(phase: CalibrationPhase, accepted: u32, refused: u32) -> Status {
        let mut s = Status::empty(ServiceId::ImuIngest.code(), ServiceState::Active.code());
        let d = &mut s.detail;
        d.calibration_phase = phase.code();
        d.calibrations_accepted = accepted;
        d.calibrations_refused = refused;
        d.calibration_needed = 200;
        d.calibration_offset_rad = [0.02, -0.01, 0.0, 0.0, 0.0, 0.1];
        s
    }

    #[test]
    fn an_accepted_collection_prints_the_offsets_in_degrees() {
        let t = Instant::now();
        let s = ingest(CalibrationPhase::Recollecting, 1, 0);
        assert_eq!(outcome(&s, 1, 0, t), Outcome::Pending);
        let s = ingest(CalibrationPhase::Done, 2, 0);
        let Outcome::Accepted(line) = outcome(&s, 1, 0, t) else {
            panic!("accepted")
        };
        assert!(line.contains("from 200 standing samples"), "{line}");
        assert!(
            line.contains("RH +1.1°, RK -0.6°") && line.contains("LA +5.7°"),
            "{line}"
        );
    }

    #[test]
    fn a_refusal_names_why_the_fix_and_what_stays_in_use() {
        let t = Instant::now();
        let mut s = ingest(CalibrationPhase::Done, 1, 1);
        let d = &mut s.detail;
        d.calibration_refusal = CalibrationRefusal::TeacherMoved.code();
        d.calibration_refusal_joint = Joint::LeftKnee.index() as u8;
        d.calibration_refusal_rad = [0.2, 0.0873];
        let Outcome::Refused(line) = outcome(&s, 1, 0, t) else {
            panic!("refused")
        };
        assert!(!line.contains('\n'));
        assert!(line.contains("left knee") || line.contains("LK") || line.contains("knee"));
        assert!(line.contains("stand still"), "the fix: {line}");
        assert!(line.contains("accepted before stays in use"), "{line}");
        // Refused with none before: the teacher stays invalid.
        s.detail.calibration_phase = CalibrationPhase::Refused.code();
        let Outcome::Refused(line) = outcome(&s, 1, 0, t) else {
            panic!("refused")
        };
        assert!(line.contains("stays invalid"), "{line}");
        assert!(detail_line(&s.detail).starts_with("calibration refused (1 accepted, 1 refused)"));
    }

    #[test]
    fn the_status_line_shows_the_phase_and_progress() {
        let mut s = ingest(CalibrationPhase::Collecting, 0, 0);
        s.detail.calibration_collected = 40;
        assert_eq!(
            detail_line(&s.detail),
            "calibration collecting: 40/200 standing samples (0 accepted, 0 refused)"
        );
        let s = ingest(CalibrationPhase::Done, 3, 1);
        assert!(
            detail_line(&s.detail)
                .starts_with("calibrated (3 accepted, 1 refused); offsets RH +1.1°")
        );
    }
}
