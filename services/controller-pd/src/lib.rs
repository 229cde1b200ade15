//! tandem-controller-pd: a plug-in controller, the smallest useful example
//! of the slot any process can fill (docs/controllers.md): a PD on the
//! tracking error θ_e = θ_des − θ_act of every joint,
//!
//! τ_des = gain · (Kp·θ_e + Kd·dθ_e/dt),
//!
//! published on `tandem/interaction_torque` under the controller name
//! [`PD_CONTROLLER`] for every `tandem/reference`. `gain` is the
//! reference's interaction gain (0 renders transparency, switches ramp).
//!
//! Gains come from the environment: [`KP_ENV`] (Nm/rad, default
//! [`DEFAULT_KP`]) and [`KD_ENV`] (Nm·s/rad, default [`DEFAULT_KD`]), the
//! same on every joint. dθ_e/dt is the backward difference over the cycles
//! between two references (10 ms each); it is 0 on the first reference and
//! after a gap of more than [`MAX_GAP_CYCLES`] cycles, so a restart or a
//! lost stretch does not kick.
//!
//! Bad input: a non-finite θ_e or a gain outside [0, 1] holds that joint's
//! previous torque (0 before the first) and is counted.
use tandem_contract::N_JOINTS;
use tandem_contract::codes::{ServiceId, encode_name};
use tandem_contract::sample::{InteractionTorque, Reference, Status};
use tandem_control::DT_CONTROL_S;
use tandem_service::Shell;
pub use tandem_service::controller::Ports;
use tandem_service::controller::{self, TorqueLaw};

/// Name this controller publishes under (`tandem set controller pd`).
pub const PD_CONTROLLER: &str = "pd";
/// Environment variable with Kp, Nm/rad.
pub const KP_ENV: &str = "TANDEM_PD_KP";
/// Environment variable with Kd, Nm·s/rad.
pub const KD_ENV: &str = "TANDEM_PD_KD";
/// Kp when [`KP_ENV`] is not set, Nm/rad (Z_constant's stiffness).
pub const DEFAULT_KP: f64 = 100.0;
/// Kd when [`KD_ENV`] is not set, Nm·s/rad.
pub const DEFAULT_KD: f64 = 2.0;
/// Largest gap between references still differentiated, cycles.
pub const MAX_GAP_CYCLES: u64 = 5;
/// Largest accepted gain, Nm/rad or Nm·s/rad: far above any rendered
/// stiffness, so only a typo is refused.
pub const MAX_GAIN: f64 = 10_000.0;

/// Why the PD gains were refused; names the problem and the fix.
#[derive(Debug, Clone, PartialEq)]
pub struct GainError(pub String);

impl core::fmt::Display for GainError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for GainError {}

/// PD gains, the same on every joint.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PdGains {
    /// Nm/rad.
    pub kp_nm_per_rad: f64,
    /// Nm·s/rad.
    pub kd_nm_s_per_rad: f64,
}

impl PdGains {
    pub fn new(kp_nm_per_rad: f64, kd_nm_s_per_rad: f64) -> Result<PdGains, GainError> {
        for (name, v) in [(KP_ENV, kp_nm_per_rad), (KD_ENV, kd_nm_s_per_rad)] {
            if !(v.is_finite() && (0.0..=MAX_GAIN).contains(&v)) {
                return Err(GainError(format!(
                    "{name} = {v} is not a gain in 0..={MAX_GAIN}: give a non-negative number, e.g. {name}=100"
                )));
            }
        }
        Ok(PdGains {
            kp_nm_per_rad,
            kd_nm_s_per_rad,
        })
    }

    /// From [`KP_ENV`] and [`KD_ENV`], defaults where unset.
    pub fn from_env() -> Result<PdGains, GainError> {
        let read = |name: &str, default: f64| match std::env::var(name) {
            Err(_) => Ok(default),
            Ok(s) => s.trim().parse::<f64>().map_err(|_| {
                GainError(format!(
                    "{name}={s:?} is not a number: give the gain as a decimal, e.g. {name}=100"
                ))
            }),
        };
        PdGains::new(read(KP_ENV, DEFAULT_KP)?, read(KD_ENV, DEFAULT_KD)?)
    }
}

/// The PD's state between cycles.
pub struct Pd {
    gains: PdGains,
    name: [u8; 16],
    last: Option<(u64, [f64; N_JOINTS])>,
    tau: [f64; N_JOINTS],
    rejected: u64,
    cycles: u64,
}

impl Pd {
    pub fn new(gains: PdGains) -> Pd {
        Pd {
            gains,
            name: encode_name(PD_CONTROLLER).expect("short ASCII name"),
            last: None,
            tau: [0.0; N_JOINTS],
            rejected: 0,
            cycles: 0,
        }
    }

    pub fn rejected_inputs(&self) -> u64 {
        self.rejected
    }

    /// One reference → its torque (header copied, not yet stamped).
    pub fn step(&mut self, r: &Reference) -> InteractionTorque {
        self.cycles += 1;
        let mut theta_e = [0.0; N_JOINTS];
        for (e, (d, a)) in theta_e
            .iter_mut()
            .zip(r.theta_des_rad.iter().zip(&r.theta_act_rad))
        {
            *e = d - a;
        }
        let gain_ok = r.gain.is_finite() && (0.0..=1.0).contains(&r.gain);
        let dt = self.last.and_then(|(c, prev)| {
            let gap = r
                .header
                .cycle
                .checked_sub(c)
                .filter(|g| (1..=MAX_GAP_CYCLES).contains(g))?;
            Some((gap as f64 * DT_CONTROL_S, prev))
        });
        let mut held = [false; N_JOINTS];
        for j in 0..N_JOINTS {
            if !gain_ok || !theta_e[j].is_finite() {
                self.rejected += 1;
                held[j] = true;
                continue;
            }
            let rate = dt
                .filter(|(_, prev)| prev[j].is_finite())
                .map(|(dt, prev)| (theta_e[j] - prev[j]) / dt)
                .unwrap_or(0.0);
            self.tau[j] = r.gain
                * (self.gains.kp_nm_per_rad * theta_e[j] + self.gains.kd_nm_s_per_rad * rate);
        }
        // A non-finite error is kept out of the derivative memory and the output.
        let mut memory = theta_e;
        for j in 0..N_JOINTS {
            if held[j] {
                memory[j] = self.last.map(|(_, p)| p[j]).unwrap_or(0.0);
                theta_e[j] = 0.0;
            }
        }
        self.last = Some((r.header.cycle, memory));
        InteractionTorque {
            header: r.header,
            tau_des_nm: self.tau,
            theta_e_rad: theta_e,
            controller: self.name,
        }
    }

    /// The loop body, [`controller::run_once`] with this law: answers every
    /// queued reference in order, stamped `Stage::Controller`. Returns how
    /// many were published and the newest one's latency from its cycle
    /// start, ns.
    pub fn run_once(&mut self, ports: &Ports, clock: impl Fn() -> u64) -> (u32, Option<u64>) {
        controller::run_once(self, ports, clock)
    }

    pub fn fill_status(&self, s: &mut Status) {
        s.cycles = self.cycles;
        s.rejected_inputs = self.rejected;
        s.detail.controller = encode_name(PD_CONTROLLER).unwrap_or([0; 16]);
    }
}

impl TorqueLaw for Pd {
    const NAME: &'static str = "controller-pd";
    const ID: ServiceId = ServiceId::Controller;

    fn create(_shell: &Shell) -> Result<Self, String> {
        let gains = PdGains::from_env().map_err(|e| format!("controller-pd: {e}"))?;
        Ok(Pd::new(gains))
    }

    fn torque(&mut self, r: &Reference) -> InteractionTorque {
        self.step(r)
    }

    fn fill_status(&self, s: &mut Status) {
        Pd::fill_status(self, s)
    }
}
