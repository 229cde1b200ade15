//! tandem-impedance: virtual interaction control (paper, "Virtual
//! Interaction Control"): τ_des = gain · Z(s)·(θ_des − θ_act) per joint, as
//! a service publishing under the controller name `impedance`.
//!
//! Input: `tandem/reference` (wakes the stage). Output:
//! `tandem/interaction_torque`, one per reference, header copied and
//! `Stage::Controller` stamped.
//!
//! Operator commands: `SetProfile` (a `[profiles.NAME]` of the config, all
//! joints) and `SetImpedance` (the joints of the mask, each its own
//! parameters); both ramp over `impedance.ramp_s`, so torque never jumps. A
//! refused command (unknown profile, invalid parameters, empty mask)
//! changes nothing, is counted in `Status.rejected_inputs` and sets
//! `fault::BAD_INPUT` until the next accepted command.
use tandem_config::Config;
use tandem_contract::codes::{
    CommandKind, CommandResult, ServiceId, decode_name, encode_name, fault,
};
use tandem_contract::sample::ALL_JOINTS;
use tandem_contract::sample::{
    ImpedanceWire, InteractionTorque, OperatorCommand, Reference, Status,
};
use tandem_contract::{Joint, N_JOINTS};
use tandem_control::impedance::{ImpedanceParams, JointSelection};
use tandem_control::stages::{IMPEDANCE_CONTROLLER, ImpedanceStage};
pub use tandem_service::controller::Ports;
use tandem_service::controller::{self, TorqueLaw};
use tandem_service::{Reply, Shell};

/// A named profile of [profiles] as the control library's parameters (same
/// on all joints); refused with the known names, or with what is invalid.
pub fn impedance_params(config: &Config, profile: &str) -> Result<ImpedanceParams, String> {
    let p = config.profile(profile)?;
    let params = ImpedanceParams {
        k_low_nm_per_rad: p.k_low,
        k_high_nm_per_rad: p.k_high,
        f_cut_hz: p.f_cut_hz,
    };
    params
        .validate()
        .map_err(|e| format!("profile `{profile}`: {e}"))?;
    Ok(params)
}

/// The impedance stage rendering `profile` on every joint, ramped over
/// `impedance.ramp_s`. The service and the lockstep simulation both build
/// it here.
pub fn stage_from_config(config: &Config, profile: &str) -> Result<ImpedanceStage, String> {
    let p = impedance_params(config, profile)?;
    ImpedanceStage::new([p; N_JOINTS], config.impedance.ramp_s).map_err(|e| e.to_string())
}

/// The service's state between cycles.
pub struct ImpedanceService {
    stage: ImpedanceStage,
    config: Config,
    refused_commands: u64,
    command_fault: bool,
    cycles: u64,
    /// The profile last applied to every joint (empty after a per-joint change).
    profile: [u8; 16],
}

impl ImpedanceService {
    /// The stage at the configured start profile (`impedance.profile`).
    pub fn new(config: Config) -> Result<ImpedanceService, String> {
        let stage = stage_from_config(&config, &config.impedance.profile)?;
        let profile = encode_name(&config.impedance.profile).unwrap_or([0; 16]);
        Ok(ImpedanceService {
            profile,
            stage,
            config,
            refused_commands: 0,
            command_fault: false,
            cycles: 0,
        })
    }

    pub fn stage(&self) -> &ImpedanceStage {
        &self.stage
    }

    /// Acts on `SetProfile` (an unknown profile is refused as such) and
    /// `SetImpedance` (invalid values are refused, no joint changed);
    /// other kinds are not this service's.
    pub fn on_command(&mut self, c: &OperatorCommand) -> Reply {
        let (result, refusal) = if c.kind == CommandKind::SetProfile.code() {
            (self.set_profile(c), CommandResult::UnknownName)
        } else if c.kind == CommandKind::SetImpedance.code() {
            (self.set_impedance(c), CommandResult::InvalidValue)
        } else {
            return Reply::IGNORED;
        };
        self.command_fault = result.is_err();
        if result.is_err() {
            self.refused_commands += 1;
        }
        Reply::done_or(result.is_ok(), refusal)
    }

    fn set_profile(&mut self, c: &OperatorCommand) -> Result<(), ()> {
        let name = decode_name(&c.name).ok_or(())?;
        let p = impedance_params(&self.config, name).map_err(|_| ())?;
        self.stage
            .set_params(JointSelection::All, p)
            .map_err(|_| ())?;
        // A name longer than the status field shows as no profile.
        self.profile = encode_name(name).unwrap_or([0; 16]);
        Ok(())
    }

    fn set_impedance(&mut self, c: &OperatorCommand) -> Result<(), ()> {
        if c.joints == 0 || c.joints & !ALL_JOINTS != 0 {
            return Err(());
        }
        // Validate every selected joint first, so a refusal changes no joint.
        let params = |j: Joint| {
            let w = c.impedance[j.index()];
            ImpedanceParams {
                k_low_nm_per_rad: w.k_low_nm_per_rad,
                k_high_nm_per_rad: w.k_high_nm_per_rad,
                f_cut_hz: w.f_cut_hz,
            }
        };
        let selected = |j: Joint| c.joints & (1 << j.index()) != 0;
        for j in Joint::ALL.into_iter().filter(|&j| selected(j)) {
            params(j)
                .validate_for_period(tandem_control::DT_CONTROL_S)
                .map_err(|_| ())?;
        }
        self.profile = [0; 16];
        for j in Joint::ALL.into_iter().filter(|&j| selected(j)) {
            self.stage
                .set_params(JointSelection::One(j), params(j))
                .map_err(|_| ())?;
        }
        Ok(())
    }

    /// One cycle: the torque for `r`, not yet stamped.
    pub fn cycle(&mut self, r: &Reference) -> InteractionTorque {
        self.cycles += 1;
        self.stage.step(r)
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
        s.rejected_inputs = self.stage.rejected_inputs() + self.refused_commands;
        s.detail.controller = encode_name(IMPEDANCE_CONTROLLER).unwrap_or([0; 16]);
        s.detail.profile = self.profile;
        for (w, p) in s
            .detail
            .impedance
            .iter_mut()
            .zip(self.stage.impedance().target_params())
        {
            *w = ImpedanceWire {
                k_low_nm_per_rad: p.k_low_nm_per_rad,
                k_high_nm_per_rad: p.k_high_nm_per_rad,
                f_cut_hz: p.f_cut_hz,
            };
        }
        s.faults = if self.command_fault {
            fault::BAD_INPUT
        } else {
            0
        };
    }

    pub fn refused_commands(&self) -> u64 {
        self.refused_commands
    }
}

impl TorqueLaw for ImpedanceService {
    const NAME: &'static str = "impedance";
    const ID: ServiceId = ServiceId::Impedance;

    fn create(shell: &Shell) -> Result<Self, String> {
        ImpedanceService::new(shell.config.clone()).map_err(|e| format!("impedance: {e}"))
    }

    fn torque(&mut self, r: &Reference) -> InteractionTorque {
        self.cycle(r)
    }

    fn on_command(&mut self, c: &OperatorCommand) -> Reply {
        ImpedanceService::on_command(self, c)
    }

    fn fill_status(&self, s: &mut Status) {
        ImpedanceService::fill_status(self, s)
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;

    #[test]
    fn every_profile_builds_a_stage_from_the_embedded_config() {
        let c = Config::embedded();
        for name in c.profile_names() {
            stage_from_config(&c, name).unwrap();
        }
        let e = stage_from_config(&c, "nope").err().unwrap();
        assert!(e.contains("unknown impedance profile `nope`"), "{e}");
    }
}
