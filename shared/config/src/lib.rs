//! The one TOML file that describes a tandem installation
//! (`deploy/config/tandem.toml`), parsed and validated.
//!
//! Every key is known: an unknown key, a value out of range or an
//! inconsistent pair is refused with one line naming the key, the value and
//! the fix. Degrees in the file, SI from the accessors.
use std::collections::BTreeMap;
use std::fmt;
use std::path::Path;

use serde::Deserialize;
use tandem_contract::{JointArray, JointKind, N_JOINTS};

mod convert;
pub use convert::*;

/// The configuration shipped with tandem, embedded in every binary.
pub const EMBEDDED_DEFAULT: &str = include_str!("../../../deploy/config/tandem.toml");

/// A configuration that cannot be used, in one line: where, what, and the fix.
#[derive(Debug, Clone, PartialEq)]
pub struct ConfigError {
    /// File name or `embedded default`.
    pub origin: String,
    /// Line in the file, when known.
    pub line: Option<usize>,
    /// Dotted key, e.g. `safety.max_duty_pct`, when known.
    pub key: Option<String>,
    /// Problem and fix.
    pub message: String,
}

impl fmt::Display for ConfigError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}", self.origin)?;
        if let Some(line) = self.line {
            write!(f, " line {line}")?;
        }
        write!(f, ": ")?;
        if let Some(key) = &self.key {
            write!(f, "`{key}` ")?;
        }
        write!(f, "{}", self.message)
    }
}

impl std::error::Error for ConfigError {}

/// `{ hip = …, knee = …, ankle = … }`: one value per joint kind, both legs.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerKind {
    pub hip: f64,
    pub knee: f64,
    pub ankle: f64,
}

impl PerKind {
    pub fn get(&self, kind: JointKind) -> f64 {
        match kind {
            JointKind::Hip => self.hip,
            JointKind::Knee => self.knee,
            JointKind::Ankle => self.ankle,
        }
    }

    /// The same value for the joint of each leg, in joint order.
    pub fn to_joints(&self) -> JointArray {
        let mut out = [0.0; N_JOINTS];
        for j in tandem_contract::Joint::ALL {
            out[j.index()] = self.get(j.kind());
        }
        out
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Exoskeleton {
    pub thigh_length_m: f64,
    pub shank_length_m: f64,
    pub backpack_mass_kg: f64,
    pub backpack_com_up_m: f64,
    pub backpack_com_forward_m: f64,
    pub thigh_mass_kg: f64,
    pub shank_mass_kg: f64,
    pub foot_mass_kg: f64,
    pub foot_com_forward_m: f64,
    pub foot_com_down_m: f64,
}

/// `[min, max]` per joint kind, degrees.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RomDeg {
    pub hip_deg: [f64; 2],
    pub knee_deg: [f64; 2],
    pub ankle_deg: [f64; 2],
}

impl RomDeg {
    pub fn get(&self, kind: JointKind) -> [f64; 2] {
        match kind {
            JointKind::Hip => self.hip_deg,
            JointKind::Knee => self.knee_deg,
            JointKind::Ankle => self.ankle_deg,
        }
    }

    /// `(min, max)` per joint in rad.
    pub fn to_rad(&self) -> (JointArray, JointArray) {
        let mut lo = [0.0; N_JOINTS];
        let mut hi = [0.0; N_JOINTS];
        for j in tandem_contract::Joint::ALL {
            let [a, b] = self.get(j.kind());
            lo[j.index()] = a.to_radians();
            hi[j.index()] = b.to_radians();
        }
        (lo, hi)
    }
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Patient {
    pub body_mass_kg: f64,
    pub height_m: f64,
    pub rom: RomDeg,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Safety {
    pub max_torque_rate_nm_per_s: f64,
    pub max_interaction_torque_nm: PerKind,
    pub max_duty_pct: f64,
    pub rom_margin_deg: f64,
    pub command_watchdog_cycles: u32,
    pub telemetry_timeout_ms: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ImpedanceSection {
    pub profile: String,
    pub ramp_s: f64,
}

/// One impedance profile, stiffness in Nm/rad.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Profile {
    pub k_low: f64,
    pub k_high: f64,
    pub f_cut_hz: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectorSection {
    pub source: String,
    pub fade_s: f64,
    pub teacher_stale_after_s: f64,
    pub teacher_recover_after_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StanceSection {
    pub on_threshold: f64,
    pub off_threshold: f64,
    pub min_hold_cycles: u32,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PdSection {
    pub kp_pct_per_nm: PerKind,
    pub kd_pct_s_per_nm: PerKind,
    pub kff_pct_per_nm: PerKind,
    pub derivative_cutoff_hz: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionSection {
    pub viscous_pct_per_rad_s: PerKind,
    pub coulomb_pct: PerKind,
    pub smoothing_rad_s: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WeccSection {
    pub gravity_enabled: bool,
    pub stance: StanceSection,
    pub pd: PdSection,
    pub friction: FrictionSection,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bus {
    /// SocketCAN interface name.
    pub name: String,
    /// Frame IDs that travel on this bus.
    pub ids: Vec<u16>,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Can {
    pub bitrate: u32,
    pub telemetry_rate_hz: u32,
    pub pressure_full_scale: u8,
    /// A bus fault (down, bus-off, error-passive, error frames, a full
    /// transmit queue) holds the safe state until the bus has been healthy
    /// this long, ms (default 50).
    #[serde(default = "default_bus_error_hold_ms")]
    pub bus_error_hold_ms: f64,
    /// Frames one bus may deliver per 1 kHz tick; a flood beyond it waits
    /// for the next tick and is counted (default 256).
    #[serde(default = "default_max_rx_per_tick")]
    pub max_rx_per_tick: u32,
    pub bus: Vec<Bus>,
}

fn default_bus_error_hold_ms() -> f64 {
    50.0
}

fn default_max_rx_per_tick() -> u32 {
    256
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Imu {
    pub source: String,
    pub replay_file: String,
    pub rate_hz: f64,
    pub calibration_samples: u32,
    pub calibration_max_spread_deg: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimStudent {
    pub stance_stiffness_nm_per_rad_kg: PerKind,
    pub swing_stiffness_nm_per_rad_kg: PerKind,
    pub phase_pull_per_s: f64,
    pub adaptation_time_s: f64,
    pub adaptation_fraction: f64,
    pub cadence_sd: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimTeacher {
    pub body_mass_kg: f64,
    pub height_m: f64,
    pub cadence_scale: f64,
    pub standing_s: f64,
    pub orientation_noise_deg: f64,
    pub dropout_probability: f64,
    pub obstacle_clearance_m: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SimDevice {
    pub command_timeout_s: f64,
}

/// The simulated hardware.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Sim {
    pub treadmill_speed_kmh: f64,
    pub student: SimStudent,
    pub teacher: SimTeacher,
    pub device: SimDevice,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Supervisor {
    /// "never" or "on-failure".
    pub restart: String,
    pub max_restarts: u32,
}

#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ServiceSched {
    /// SCHED_FIFO priority 1..99; 0 = SCHED_OTHER.
    pub priority: u8,
    /// CPU to pin to.
    pub cpu: usize,
}

/// Pass thresholds of `tandem audit` (the latency audit of a lab PC).
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Audit {
    /// 100 Hz cycles allowed whose command reached can-io later than one
    /// control period (10 ms) after the cycle start; 0 for patient use.
    pub max_deadline_misses: u64,
    /// 1 kHz ticks allowed to be skipped (a wake-up a whole tick late).
    pub max_missed_ticks: u64,
    /// Chain latency p99 budget (state published → command in can-io), µs.
    pub chain_p99_budget_us: f64,
    /// Tick lateness p99 budget (actual wake − scheduled), µs.
    pub tick_p99_budget_us: f64,
}

#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Realtime {
    pub lock_memory: bool,
    pub prefault_stack_kb: u32,
    pub services: BTreeMap<String, ServiceSched>,
}

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub exoskeleton: Exoskeleton,
    pub rom: RomDeg,
    pub patient: Patient,
    pub safety: Safety,
    pub impedance: ImpedanceSection,
    pub profiles: BTreeMap<String, Profile>,
    pub selector: SelectorSection,
    pub wecc: WeccSection,
    pub can: Can,
    pub imu: Imu,
    pub sim: Sim,
    pub supervisor: Supervisor,
    pub realtime: Realtime,
    pub audit: Audit,
}

/// Process names the scheduling plan may name.
pub const SERVICE_NAMES: &[&str] = &[
    "can-io",
    "imu-ingest",
    "trajectory",
    "impedance",
    "wecc",
    "sim",
    "recorder",
    "supervisor",
    "controller",
];

impl Config {
    /// The embedded default (`deploy/config/tandem.toml` of this build).
    pub fn embedded() -> Config {
        Config::parse(EMBEDDED_DEFAULT, "embedded default config")
            .expect("the embedded default config is valid (tested)")
    }

    /// Reads and validates a file.
    pub fn load(path: &Path) -> Result<Config, ConfigError> {
        let origin = path.display().to_string();
        let text = std::fs::read_to_string(path).map_err(|e| ConfigError {
            origin: origin.clone(),
            line: None,
            key: None,
            message: format!(
                "cannot be read ({e}); pass an existing file with --config, or omit it to use the embedded default"
            ),
        })?;
        Config::parse(&text, &origin)
    }

    /// Parses and validates TOML text; `origin` names it in errors.
    pub fn parse(text: &str, origin: &str) -> Result<Config, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| {
            let line = e.span().map(|s| line_of(text, s.start));
            let msg = e.message().replace('\n', " ");
            let fix = if msg.starts_with("unknown field") {
                "; fix the spelling or remove the key (every key is listed in deploy/config/tandem.toml)"
            } else if msg.starts_with("missing field") {
                "; add it (see deploy/config/tandem.toml for its meaning and default)"
            } else {
                "; see deploy/config/tandem.toml for the expected form"
            };
            ConfigError {
                origin: origin.to_string(),
                line,
                key: None,
                message: format!("{msg}{fix}"),
            }
        })?;
        config.validate().map_err(|(key, message)| ConfigError {
            origin: origin.to_string(),
            line: find_key_line(text, &key),
            key: Some(key),
            message,
        })?;
        Ok(config)
    }

    /// Looks up a profile by name (`Z_stiff`, `Z3`, …).
    pub fn profile(&self, name: &str) -> Result<Profile, String> {
        self.profiles.get(name).copied().ok_or_else(|| {
            format!(
                "unknown impedance profile `{name}`; choose one of {} (or add it under [profiles] in the config)",
                self.profile_names().join(", ")
            )
        })
    }

    pub fn profile_names(&self) -> Vec<&str> {
        self.profiles.keys().map(String::as_str).collect()
    }

    /// The ROM that is rendered: the device's intersected with the
    /// patient's, `(min, max)` in rad per joint.
    pub fn effective_rom_rad(&self) -> (JointArray, JointArray) {
        let (dlo, dhi) = self.rom.to_rad();
        let (plo, phi) = self.patient.rom.to_rad();
        let mut lo = [0.0; N_JOINTS];
        let mut hi = [0.0; N_JOINTS];
        for i in 0..N_JOINTS {
            lo[i] = dlo[i].max(plo[i]);
            hi[i] = dhi[i].min(phi[i]);
        }
        (lo, hi)
    }

    /// The bus a frame ID travels on.
    pub fn bus_of(&self, id: u16) -> Option<&str> {
        self.can
            .bus
            .iter()
            .find(|b| b.ids.contains(&id))
            .map(|b| b.name.as_str())
    }

    fn validate(&self) -> Result<(), (String, String)> {
        let e = &self.exoskeleton;
        within(
            "exoskeleton.thigh_length_m",
            e.thigh_length_m,
            0.2,
            0.7,
            "m",
        )?;
        within(
            "exoskeleton.shank_length_m",
            e.shank_length_m,
            0.2,
            0.7,
            "m",
        )?;
        within(
            "exoskeleton.backpack_mass_kg",
            e.backpack_mass_kg,
            0.0,
            30.0,
            "kg",
        )?;
        within(
            "exoskeleton.backpack_com_up_m",
            e.backpack_com_up_m,
            -0.3,
            0.6,
            "m",
        )?;
        within(
            "exoskeleton.backpack_com_forward_m",
            e.backpack_com_forward_m,
            -0.4,
            0.4,
            "m",
        )?;
        within(
            "exoskeleton.thigh_mass_kg",
            e.thigh_mass_kg,
            0.0,
            15.0,
            "kg",
        )?;
        within(
            "exoskeleton.shank_mass_kg",
            e.shank_mass_kg,
            0.0,
            15.0,
            "kg",
        )?;
        within("exoskeleton.foot_mass_kg", e.foot_mass_kg, 0.0, 5.0, "kg")?;
        within(
            "exoskeleton.foot_com_forward_m",
            e.foot_com_forward_m,
            -0.1,
            0.3,
            "m",
        )?;
        within(
            "exoskeleton.foot_com_down_m",
            e.foot_com_down_m,
            -0.1,
            0.2,
            "m",
        )?;

        validate_rom(
            "rom",
            &self.rom,
            &RomDeg {
                hip_deg: [-30.0, 105.0],
                knee_deg: [-5.0, 105.0],
                ankle_deg: [-30.0, 30.0],
            },
        )?;
        validate_rom("patient.rom", &self.patient.rom, &self.rom)?;

        // Exo-H3 manual: subjects 40–100 kg, 110–210 cm.
        within(
            "patient.body_mass_kg",
            self.patient.body_mass_kg,
            40.0,
            100.0,
            "kg",
        )?;
        within("patient.height_m", self.patient.height_m, 1.10, 2.10, "m")?;

        let s = &self.safety;
        within_open(
            "safety.max_torque_rate_nm_per_s",
            s.max_torque_rate_nm_per_s,
            0.0,
            1000.0,
            "Nm/s (the paper uses 200)",
        )?;
        for kind in JointKind::ALL {
            within_open(
                &format!("safety.max_interaction_torque_nm.{}", kind.name()),
                s.max_interaction_torque_nm.get(kind),
                0.0,
                50.0,
                "Nm (the MC's torque loop caps at 50 Nm)",
            )?;
        }
        within_open("safety.max_duty_pct", s.max_duty_pct, 0.0, 100.0, "%")?;
        within("safety.rom_margin_deg", s.rom_margin_deg, 0.0, 20.0, "deg")?;
        within_u(
            "safety.command_watchdog_cycles",
            s.command_watchdog_cycles as u64,
            1,
            50,
        )?;
        within_open(
            "safety.telemetry_timeout_ms",
            s.telemetry_timeout_ms,
            1.0,
            500.0,
            "ms",
        )?;

        within("impedance.ramp_s", self.impedance.ramp_s, 0.0, 10.0, "s")?;
        for (name, p) in &self.profiles {
            within(
                &format!("profiles.{name}.k_low"),
                p.k_low,
                0.0,
                2000.0,
                "Nm/rad",
            )?;
            within(
                &format!("profiles.{name}.k_high"),
                p.k_high,
                0.0,
                2000.0,
                "Nm/rad",
            )?;
            within_open(
                &format!("profiles.{name}.f_cut_hz"),
                p.f_cut_hz,
                0.0,
                50.0,
                "Hz (below the 50 Hz Nyquist frequency of the 100 Hz loop)",
            )?;
        }
        if !self.profiles.contains_key(&self.impedance.profile) {
            return Err((
                "impedance.profile".into(),
                format!(
                    "= {:?} is not a profile; choose one of {}",
                    self.impedance.profile,
                    self.profile_names().join(", ")
                ),
            ));
        }

        let sel = &self.selector;
        one_of(
            "selector.source",
            &sel.source,
            &["transparent", "imu", "playback"],
        )?;
        within("selector.fade_s", sel.fade_s, 0.0, 10.0, "s")?;
        within_open(
            "selector.teacher_stale_after_s",
            sel.teacher_stale_after_s,
            0.0,
            1.0,
            "s",
        )?;
        within(
            "selector.teacher_recover_after_s",
            sel.teacher_recover_after_s,
            0.0,
            10.0,
            "s",
        )?;

        let st = &self.wecc.stance;
        within(
            "wecc.stance.on_threshold",
            st.on_threshold,
            0.0,
            1.0,
            "(normalized pressure)",
        )?;
        within(
            "wecc.stance.off_threshold",
            st.off_threshold,
            0.0,
            1.0,
            "(normalized pressure)",
        )?;
        if st.off_threshold >= st.on_threshold {
            return Err((
                "wecc.stance.off_threshold".into(),
                format!(
                    "= {} must be below wecc.stance.on_threshold = {} for hysteresis; lower it (e.g. half of on_threshold)",
                    st.off_threshold, st.on_threshold
                ),
            ));
        }
        within_u(
            "wecc.stance.min_hold_cycles",
            st.min_hold_cycles as u64,
            0,
            100,
        )?;
        let pd = &self.wecc.pd;
        for kind in JointKind::ALL {
            let k = kind.name();
            within(
                &format!("wecc.pd.kp_pct_per_nm.{k}"),
                pd.kp_pct_per_nm.get(kind),
                0.0,
                20.0,
                "%/Nm",
            )?;
            within(
                &format!("wecc.pd.kd_pct_s_per_nm.{k}"),
                pd.kd_pct_s_per_nm.get(kind),
                0.0,
                2.0,
                "%·s/Nm",
            )?;
            within(
                &format!("wecc.pd.kff_pct_per_nm.{k}"),
                pd.kff_pct_per_nm.get(kind),
                0.0,
                20.0,
                "%/Nm",
            )?;
            let f = &self.wecc.friction;
            within(
                &format!("wecc.friction.viscous_pct_per_rad_s.{k}"),
                f.viscous_pct_per_rad_s.get(kind),
                0.0,
                50.0,
                "%/(rad/s)",
            )?;
            within(
                &format!("wecc.friction.coulomb_pct.{k}"),
                f.coulomb_pct.get(kind),
                0.0,
                30.0,
                "%",
            )?;
        }
        within_open(
            "wecc.pd.derivative_cutoff_hz",
            pd.derivative_cutoff_hz,
            0.0,
            50.0,
            "Hz",
        )?;
        within_open(
            "wecc.friction.smoothing_rad_s",
            self.wecc.friction.smoothing_rad_s,
            0.0,
            10.0,
            "rad/s",
        )?;

        let can = &self.can;
        if can.bitrate != 1_000_000 {
            return Err((
                "can.bitrate".into(),
                format!(
                    "= {} is not the Exo-H3's bitrate; set it to 1000000 (1 Mbit/s)",
                    can.bitrate
                ),
            ));
        }
        within_u(
            "can.telemetry_rate_hz",
            can.telemetry_rate_hz as u64,
            100,
            1000,
        )?;
        if can.pressure_full_scale == 0 {
            return Err((
                "can.pressure_full_scale".into(),
                "= 0 would divide by zero; set the raw byte that reads as full contact (255 by default)".into(),
            ));
        }
        within(
            "can.bus_error_hold_ms",
            can.bus_error_hold_ms,
            0.0,
            10_000.0,
            "ms",
        )?;
        within_u(
            "can.max_rx_per_tick",
            u64::from(can.max_rx_per_tick),
            16,
            100_000,
        )?;
        if can.bus.is_empty() || can.bus.len() > 2 {
            return Err((
                "can.bus".into(),
                format!(
                    "has {} buses; list one or two [[can.bus]] entries",
                    can.bus.len()
                ),
            ));
        }
        for (i, bus) in can.bus.iter().enumerate() {
            if bus.name.is_empty() || bus.name.len() > 15 {
                return Err((
                    format!("can.bus[{i}].name"),
                    format!(
                        "= {:?} is not an interface name; use e.g. \"can0\" (at most 15 characters)",
                        bus.name
                    ),
                ));
            }
            for &id in &bus.ids {
                if id > 0x7ff {
                    return Err((
                        format!("can.bus[{i}].ids"),
                        format!("contains {id}, not a standard 11-bit ID; use IDs 0..2047"),
                    ));
                }
                if can.bus[..i].iter().any(|b| b.ids.contains(&id)) {
                    return Err((
                        format!("can.bus[{i}].ids"),
                        format!(
                            "contains {id}, which another bus already carries; list each ID on one bus"
                        ),
                    ));
                }
            }
        }
        for required in [50u16, 51, 52, 53, 54, 55, 56, 57, 58, 59, 71, 83, 84, 85] {
            if !can.bus.iter().any(|b| b.ids.contains(&required)) {
                return Err((
                    "can.bus".into(),
                    format!(
                        "no bus carries frame ID {required}, which tandem needs; add it to one [[can.bus]] ids list"
                    ),
                ));
            }
        }

        let imu = &self.imu;
        one_of("imu.source", &imu.source, &["sim", "replay", "hub"])?;
        if imu.source == "replay" && imu.replay_file.is_empty() {
            return Err((
                "imu.replay_file".into(),
                "is empty but imu.source = \"replay\"; name the recorded CSV to replay".into(),
            ));
        }
        within_open("imu.rate_hz", imu.rate_hz, 0.0, 1000.0, "Hz")?;
        within_u(
            "imu.calibration_samples",
            imu.calibration_samples as u64,
            10,
            10_000,
        )?;
        within_open(
            "imu.calibration_max_spread_deg",
            imu.calibration_max_spread_deg,
            0.0,
            20.0,
            "deg",
        )?;

        one_of(
            "supervisor.restart",
            &self.supervisor.restart,
            &["never", "on-failure"],
        )?;
        within_u(
            "supervisor.max_restarts",
            self.supervisor.max_restarts as u64,
            0,
            100,
        )?;

        let a = &self.audit;
        within_u(
            "audit.max_deadline_misses",
            a.max_deadline_misses,
            0,
            1_000_000,
        )?;
        within_u("audit.max_missed_ticks", a.max_missed_ticks, 0, 1_000_000)?;
        within_open(
            "audit.chain_p99_budget_us",
            a.chain_p99_budget_us,
            0.0,
            10_000.0,
            "µs",
        )?;
        within_open(
            "audit.tick_p99_budget_us",
            a.tick_p99_budget_us,
            0.0,
            1_000.0,
            "µs",
        )?;

        let rt = &self.realtime;
        within_u(
            "realtime.prefault_stack_kb",
            rt.prefault_stack_kb as u64,
            0,
            65_536,
        )?;
        for (name, sched) in &rt.services {
            if !SERVICE_NAMES.contains(&name.as_str()) {
                return Err((
                    format!("realtime.services.{name}"),
                    format!(
                        "is not a tandem process; use one of {}",
                        SERVICE_NAMES.join(", ")
                    ),
                ));
            }
            within_u(
                &format!("realtime.services.{name}.priority"),
                sched.priority as u64,
                0,
                99,
            )?;
            within_u(
                &format!("realtime.services.{name}.cpu"),
                sched.cpu as u64,
                0,
                1023,
            )?;
        }
        Ok(())
    }
}

fn line_of(text: &str, offset: usize) -> usize {
    text[..offset.min(text.len())].matches('\n').count() + 1
}

/// Best-effort line of a dotted key (`a.b.c`, indexes like `bus[1]` ignored),
/// so that an error points where the user edits.
fn find_key_line(text: &str, key: &str) -> Option<usize> {
    let mut clean = String::with_capacity(key.len());
    let mut skip = false;
    for c in key.chars() {
        match c {
            '[' => skip = true,
            ']' => skip = false,
            _ if !skip => clean.push(c),
            _ => {}
        }
    }
    let mut table = String::new();
    let mut header_line = None;
    for (i, raw) in text.lines().enumerate() {
        let line = raw.trim();
        if line.starts_with('[') {
            table = line
                .trim_matches(|c| c == '[' || c == ']')
                .trim()
                .to_string();
            if table == clean && header_line.is_none() {
                header_line = Some(i + 1);
            }
            continue;
        }
        let Some((k, _)) = line.split_once('=') else {
            continue;
        };
        if line.starts_with('#') {
            continue;
        }
        let full = if table.is_empty() {
            k.trim().to_string()
        } else {
            format!("{table}.{}", k.trim())
        };
        if clean == full || clean.starts_with(&format!("{full}.")) {
            return Some(i + 1);
        }
    }
    header_line
}

fn within(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), (String, String)> {
    if v.is_finite() && v >= lo && v <= hi {
        Ok(())
    } else {
        Err((
            key.to_string(),
            format!("= {v} is out of range; set it within [{lo}, {hi}] {unit}"),
        ))
    }
}

fn within_open(key: &str, v: f64, lo: f64, hi: f64, unit: &str) -> Result<(), (String, String)> {
    if v.is_finite() && v > lo && v <= hi {
        Ok(())
    } else {
        Err((
            key.to_string(),
            format!("= {v} is out of range; set it above {lo} and at most {hi} {unit}"),
        ))
    }
}

fn within_u(key: &str, v: u64, lo: u64, hi: u64) -> Result<(), (String, String)> {
    if (lo..=hi).contains(&v) {
        Ok(())
    } else {
        Err((
            key.to_string(),
            format!("= {v} is out of range; set it within [{lo}, {hi}]"),
        ))
    }
}

fn one_of(key: &str, v: &str, allowed: &[&str]) -> Result<(), (String, String)> {
    if allowed.contains(&v) {
        Ok(())
    } else {
        Err((
            key.to_string(),
            format!("= {v:?} is not known; use one of {}", allowed.join(", ")),
        ))
    }
}

fn validate_rom(prefix: &str, rom: &RomDeg, bound: &RomDeg) -> Result<(), (String, String)> {
    for kind in JointKind::ALL {
        let key = format!("{prefix}.{}_deg", kind.name());
        let [lo, hi] = rom.get(kind);
        let [blo, bhi] = bound.get(kind);
        if !(lo.is_finite() && hi.is_finite()) || lo >= hi {
            return Err((
                key,
                format!(
                    "= [{lo}, {hi}] is not a range; write [min, max] with min < max in degrees"
                ),
            ));
        }
        if lo < blo || hi > bhi {
            return Err((
                key,
                format!(
                    "= [{lo}, {hi}] exceeds the device range [{blo}, {bhi}] deg; narrow it to lie within"
                ),
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests;
