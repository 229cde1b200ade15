//! The device's envelope, enforced by can-io on whatever duty it is sent.
//!
//! These are rules of the Exo-H3, not of a controller: wecc and trajectory
//! limit their own output, and this layer holds even when they do not (a
//! bug, a plug-in, a hostile publisher). Every 1 kHz tick, per joint, on
//! the duty the chain asked for (command + friction compensation):
//!
//! 1. **Resume ramp**: after the safe state the duty is scaled by a gain
//!    rising linearly from 0 to 1 over `resume_ramp_s`.
//! 2. **Motor torque bound**: the drive's output torque is, to first order,
//!    `τ_m = G·(d − b·ω)` (G the stall gain in Nm per % duty, b the back-EMF
//!    duty per rad/s); the duty is held to `|d − b·ω| ≤ τ_max/G`, so the
//!    total torque (interaction + gravity + PD, whatever their split) stays
//!    within `max_motor_torque_nm` of the joint's kind. At stall this is a
//!    duty cap of `τ_max/G`; moving, the bound follows the back-EMF.
//! 3. **ROM taper**: past a ROM edge, the torque part (`d − b·ω`) that
//!    pushes further out is scaled down linearly, to 0 at `rom_taper_rad`
//!    beyond the edge (at most the hard stop's margin): inside the rendered
//!    ROM the chain has full authority, beyond it nothing drives a joint
//!    further towards the hard stop.
//! 4. **Rate limit**: the torque part changes by at most
//!    `max_duty_rate_pct_per_s · dt` per tick against the tick before (0
//!    when the motors were held): the motor's torque cannot jump, whatever
//!    the command does; the back-EMF part follows the measured speed.
//! 5. **Duty cap**: `|d| ≤ max_duty_pct`.
//!
//! And two trips, checked on each fresh telemetry set: a joint faster than
//! `max_speed_rad_s` of its kind, and a strain gauge that disagrees with the
//! motor's torque by more than `torque_mismatch_nm` for `torque_mismatch_s`
//! (a sensor, cuff or drive fault). Both latch.
//!
//! Units: duty in % of full scale (±100), torque Nm, speed rad/s, angle
//! rad, flexion positive; time s.
use tandem_contract::N_JOINTS;
use tandem_control::safety::RomLimits;

/// The envelope's parameters (from the config's `[safety]`), per joint in
/// joint order (RH, RK, RA, LH, LK, LA).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EnvelopeParams {
    /// Duty cap, % of full scale.
    pub max_duty_pct: f64,
    /// Largest change of the torque part of the duty per joint, %/s.
    pub max_duty_rate_pct_per_s: [f64; N_JOINTS],
    /// Largest motor torque per joint, Nm.
    pub max_motor_torque_nm: [f64; N_JOINTS],
    /// The drive's stall gain G, Nm per % duty.
    pub stall_nm_per_pct: f64,
    /// The drive's back-EMF b, % duty per rad/s of joint speed.
    pub back_emf_pct_per_rad_s: f64,
    /// Overspeed trip per joint, rad/s.
    pub max_speed_rad_s: [f64; N_JOINTS],
    /// Gauge − motor torque disagreement that trips, Nm …
    pub torque_mismatch_nm: f64,
    /// … when it lasts this long, s.
    pub torque_mismatch_s: f64,
    /// Distance past a ROM edge over which torque pushing further out tapers to 0, rad.
    pub rom_taper_rad: f64,
    /// Time for the output to ramp back in after the safe state, s.
    pub resume_ramp_s: f64,
}

/// What the envelope did to one tick's duty.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Limited {
    /// Joints whose duty the bound, taper, cap or rate limit changed
    /// (bit i = joint i; the resume ramp is not counted).
    pub joints: u8,
}

/// The largest of what the chain asked for, before the envelope, per joint:
/// how close nominal operation comes to the bounds.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Asked {
    /// Largest motor torque asked, |G·(d − b·ω)|, Nm.
    pub torque_nm: [f64; N_JOINTS],
    /// Largest change of the asked torque part between two ticks, %.
    pub step_pct: [f64; N_JOINTS],
}

/// The envelope's state: the duty sent last tick, the ramp, the trips.
#[derive(Debug, Clone)]
pub struct Envelope {
    p: EnvelopeParams,
    /// Duty sent on the previous tick, % (0 while the motors are held).
    last_duty: [f64; N_JOINTS],
    /// Its torque part `d − b·ω`, % (0 while the motors are held).
    last_torque_part: [f64; N_JOINTS],
    /// Resume ramp gain, 0..=1.
    gain: f64,
    /// How long each joint's gauge has disagreed with its motor, s.
    mismatch_s: [f64; N_JOINTS],
    /// The asked torque part of the last tick (None while held).
    last_asked: Option<[f64; N_JOINTS]>,
    /// The largest of what was asked since construction.
    pub asked: Asked,
}

impl Envelope {
    pub fn new(p: EnvelopeParams) -> Envelope {
        Envelope {
            p,
            last_duty: [0.0; N_JOINTS],
            last_torque_part: [0.0; N_JOINTS],
            gain: 0.0,
            mismatch_s: [0.0; N_JOINTS],
            last_asked: None,
            asked: Asked::default(),
        }
    }

    pub fn params(&self) -> &EnvelopeParams {
        &self.p
    }

    /// The motors are held (safe or starting): no duty reaches them, the
    /// ramp starts again from 0 and the rate limit from 0 duty.
    pub fn hold(&mut self) {
        self.last_duty = [0.0; N_JOINTS];
        self.last_torque_part = [0.0; N_JOINTS];
        self.last_asked = None;
        self.gain = 0.0;
    }

    /// The duty sent on the last tick, % (0 while held).
    pub fn last_duty(&self) -> [f64; N_JOINTS] {
        self.last_duty
    }

    /// The resume ramp's gain now (0 right after the safe state, 1 once ramped).
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// The duty to send for `wanted` (command + friction, %) at joint speed
    /// `omega` and angle `theta`, one tick of `dt_s` after the last.
    /// Non-finite inputs give 0 duty for that joint.
    pub fn limit(
        &mut self,
        wanted: &[f64; N_JOINTS],
        omega: &[f64; N_JOINTS],
        theta: &[f64; N_JOINTS],
        rom: &RomLimits,
        dt_s: f64,
    ) -> ([f64; N_JOINTS], Limited) {
        let p = &self.p;
        if p.resume_ramp_s > 0.0 {
            self.gain = (self.gain + dt_s / p.resume_ramp_s).min(1.0);
        } else {
            self.gain = 1.0;
        }
        let mut out = [0.0; N_JOINTS];
        let mut limited = Limited::default();
        let cap = if p.max_duty_pct.is_finite() {
            p.max_duty_pct.clamp(0.0, 100.0)
        } else {
            0.0
        };
        let mut asked_now = [0.0; N_JOINTS];
        for i in 0..N_JOINTS {
            let w = finite_or_zero(self.gain * wanted[i]);
            let (om, th) = (finite_or_zero(omega[i]), theta[i]);
            // The motor's torque part of the duty: bounded, tapered, rate-limited.
            let emf = finite_or_zero(p.back_emf_pct_per_rad_s * om);
            let asked = finite_or_zero(wanted[i]) - emf;
            asked_now[i] = asked;
            let a = &mut self.asked;
            a.torque_nm[i] = a.torque_nm[i].max((asked * p.stall_nm_per_pct).abs());
            if let Some(last) = self.last_asked {
                a.step_pct[i] = a.step_pct[i].max((asked - last[i]).abs());
            }
            let bound = (p.max_motor_torque_nm[i] / p.stall_nm_per_pct).max(0.0);
            let mut torque_part = (w - emf).clamp(-bound, bound);
            torque_part *= self.taper(torque_part, th, rom.min_rad[i], rom.max_rad[i]);
            let step = (p.max_duty_rate_pct_per_s[i] * dt_s).max(0.0);
            let prev = self.last_torque_part[i];
            torque_part = torque_part.clamp(prev - step, prev + step);
            let unlimited = (emf + torque_part - w).abs() <= 1e-9;
            let d = finite_or_zero(emf + torque_part).clamp(-cap, cap);
            if !unlimited {
                limited.joints |= 1 << i;
            }
            // The limiter's own output, before the cap: a capped tick must
            // not turn the next uncapped one into a step.
            self.last_torque_part[i] = torque_part;
            out[i] = d;
        }
        self.last_duty = out;
        self.last_asked = Some(asked_now);
        (out, limited)
    }

    /// The taper factor for a torque part of sign `t` at angle `th`: 1
    /// inside the ROM, falling to 0 at `rom_taper_rad` past the edge it
    /// pushes towards (and beyond). A non-finite angle gives 0.
    fn taper(&self, t: f64, th: f64, min: f64, max: f64) -> f64 {
        if !th.is_finite() {
            return 0.0;
        }
        let past = if t > 0.0 {
            th - max
        } else if t < 0.0 {
            min - th
        } else {
            return 1.0;
        };
        let taper = self.p.rom_taper_rad;
        if past <= 0.0 {
            1.0
        } else if taper <= 0.0 {
            0.0
        } else {
            (1.0 - past / taper).clamp(0.0, 1.0)
        }
    }

    /// Checks a fresh telemetry set; the fault bits to latch (0 if none).
    pub fn trips(
        &mut self,
        omega: &[f64; N_JOINTS],
        tau_joint: &[f64; N_JOINTS],
        tau_motor: &[f64; N_JOINTS],
        dt_s: f64,
    ) -> u32 {
        use tandem_contract::codes::fault;
        let p = &self.p;
        let mut bits = 0;
        for i in 0..N_JOINTS {
            let fast = omega[i].abs() > p.max_speed_rad_s[i] || omega[i].is_nan();
            if fast {
                bits |= fault::OVERSPEED;
            }
            let gap = (tau_joint[i] - tau_motor[i]).abs();
            if gap > p.torque_mismatch_nm || !gap.is_finite() {
                self.mismatch_s[i] += dt_s;
            } else {
                self.mismatch_s[i] = 0.0;
            }
            if self.mismatch_s[i] >= p.torque_mismatch_s {
                bits |= fault::TORQUE_IMPLAUSIBLE;
            }
        }
        bits
    }
}

fn finite_or_zero(x: f64) -> f64 {
    if x.is_finite() { x } else { 0.0 }
}
