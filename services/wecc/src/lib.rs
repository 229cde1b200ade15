//! tandem-wecc: safety module part 2 (the torque guard: rate and magnitude
//! bounds on whatever controller is plugged in) and the WECC (gravity by
//! stance, torque PD → duty), as a service.
//!
//! Inputs: `tandem/interaction_torque` (wakes the stage) and
//! `tandem/joint_state` (newest kept). Output: `tandem/drive_command`, one
//! per `JointState` cycle, with that cycle's number.
//!
//! Only samples whose `controller` field equals the selected controller
//! (default [`DEFAULT_CONTROLLER`], operator `SetController`) are rendered.
//! Switching resets nothing: the guard's rate limit and the controllers' own
//! continuity make it bumpless.
//!
//! Deadline: a cycle whose selected-controller torque has not arrived
//! [`CONTROLLER_DEADLINE_NS`] after wecc saw its `JointState` (or when the
//! next `JointState` arrives first) is rendered with the previous cycle's
//! torque if that one arrived, else by `step_without_controller` — the
//! guard ramps the interaction torque to zero at the rate limit — and the
//! service reports `degraded` (counted in `Status.controller_misses`; the
//! cycles without any torque also in `Status.degraded_cycles`).
use std::time::Duration;

use tandem_config::Config;
use tandem_contract::codes::{CommandKind, CommandResult, decode_name, encode_name, fault};
use tandem_contract::codes::{ServiceId, ServiceState};
use tandem_contract::sample::{
    DriveCommand, InteractionTorque, JointState, OperatorCommand, Stage, Status,
};
use tandem_contract::{Joint, N_JOINTS};
use tandem_control::stages::{IMPEDANCE_CONTROLLER, WeccStage, WeccStageError};
use tandem_control::wecc::{GravityModel, StanceParams, TorquePdParams, WeccParams};
use tandem_ipc::{IpcError, Pub, Sub};
use tandem_rt::clock::monotonic_ns;
use tandem_rt::latency::LatencyHistogram;
use tandem_service::{ExtraArgs, Reply, Service, Shell};

/// Standard gravity, m/s².
pub const G_M_S2: f64 = 9.80665;

/// The WECC's lumped-mass model of the fitted exoskeleton, from [exoskeleton].
pub fn gravity_model(config: &Config) -> GravityModel {
    let e = &config.exoskeleton;
    GravityModel {
        thigh_length_m: e.thigh_length_m,
        shank_length_m: e.shank_length_m,
        backpack_mass_kg: e.backpack_mass_kg,
        backpack_com_up_m: e.backpack_com_up_m,
        backpack_com_forward_m: e.backpack_com_forward_m,
        thigh_mass_kg: e.thigh_mass_kg,
        shank_mass_kg: e.shank_mass_kg,
        foot_mass_kg: e.foot_mass_kg,
        foot_com_forward_m: e.foot_com_forward_m,
        foot_com_down_m: e.foot_com_down_m,
        g_m_s2: G_M_S2,
    }
}

/// Everything the WECC step needs, from [exoskeleton], [wecc] and [safety].
pub fn wecc_params(config: &Config) -> WeccParams {
    let pd = &config.wecc.pd;
    let mut gains = [TorquePdParams {
        kp_pct_per_nm: 0.0,
        kd_pct_s_per_nm: 0.0,
        kff_pct_per_nm: 0.0,
        derivative_cutoff_hz: pd.derivative_cutoff_hz,
    }; N_JOINTS];
    for j in Joint::ALL {
        let g = &mut gains[j.index()];
        g.kp_pct_per_nm = pd.kp_pct_per_nm.get(j.kind());
        g.kd_pct_s_per_nm = pd.kd_pct_s_per_nm.get(j.kind());
        g.kff_pct_per_nm = pd.kff_pct_per_nm.get(j.kind());
    }
    WeccParams {
        gravity: gravity_model(config),
        stance: StanceParams {
            on_threshold: config.wecc.stance.on_threshold,
            off_threshold: config.wecc.stance.off_threshold,
            min_hold_cycles: config.wecc.stance.min_hold_cycles,
        },
        pd: gains,
        max_duty_pct: config.safety.max_duty_pct,
        gravity_enabled: config.wecc.gravity_enabled,
    }
}

/// The wecc stage: guard limits from [safety], WECC from [exoskeleton] and
/// [wecc]. The service and the lockstep simulation both build it here.
pub fn stage_from_config(config: &Config) -> Result<WeccStage, WeccStageError> {
    WeccStage::new(
        wecc_params(config),
        config.safety.max_interaction_torque_nm.to_joints(),
        config.safety.max_torque_rate_nm_per_s,
    )
}

/// Controller rendered at start.
pub const DEFAULT_CONTROLLER: &str = IMPEDANCE_CONTROLLER;

/// How long after a cycle's `JointState` wecc waits for the controller, ns
/// (the chain budget is 1 ms from the cycle start; 2 ms leaves margin for a
/// scheduler hiccup before the cycle is rendered without the controller).
pub const CONTROLLER_DEADLINE_NS: u64 = 2_000_000;

/// How a cycle was rendered.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Rendered {
    /// With the selected controller's torque of this cycle.
    Controller,
    /// With the selected controller's torque of the previous cycle (late by one).
    Held,
    /// Without a controller: interaction torque ramping to zero.
    Degraded,
}

/// The ports the loop body uses, opened once at start.
pub struct Ports {
    pub torque: Sub<InteractionTorque>,
    pub joint_state: Sub<JointState>,
    pub drive: Pub<DriveCommand>,
}

impl Ports {
    pub fn open(ipc: &tandem_ipc::Ipc) -> Result<Ports, IpcError> {
        Ok(Ports {
            torque: ipc.subscriber(&tandem_contract::topic::INTERACTION_TORQUE)?,
            joint_state: ipc.subscriber(&tandem_contract::topic::JOINT_STATE)?,
            drive: ipc.publisher(&tandem_contract::topic::DRIVE_COMMAND)?,
        })
    }
}

/// The service's state between cycles.
pub struct WeccService {
    stage: WeccStage,
    selected: [u8; 16],
    /// Newest `JointState` and when wecc saw it (CLOCK_MONOTONIC, ns).
    state: Option<(JointState, u64)>,
    /// Whether `state`'s cycle has been rendered.
    rendered: bool,
    /// Newest torque of the selected controller.
    torque: Option<InteractionTorque>,
    last: Option<Rendered>,
    cycles: u64,
    /// Cycles rendered without this cycle's torque of the selected controller.
    misses: u64,
    /// Of those, cycles rendered without any controller torque.
    degraded: u64,
    refused_commands: u64,
    command_fault: bool,
}

impl WeccService {
    pub fn new(stage: WeccStage) -> WeccService {
        WeccService {
            stage,
            selected: encode_name(DEFAULT_CONTROLLER).expect("short ASCII name"),
            state: None,
            rendered: true,
            torque: None,
            last: None,
            cycles: 0,
            misses: 0,
            degraded: 0,
            refused_commands: 0,
            command_fault: false,
        }
    }

    /// The controller whose samples are rendered.
    pub fn selected(&self) -> &str {
        decode_name(&self.selected).unwrap_or("")
    }

    /// How the last cycle was rendered (None before the first).
    pub fn last_rendered(&self) -> Option<Rendered> {
        self.last
    }

    pub fn stage(&self) -> &WeccStage {
        &self.stage
    }

    /// Acts on `SetController`: an empty, non-ASCII or longer than 16
    /// bytes name is refused as an invalid value.
    pub fn on_command(&mut self, c: &OperatorCommand) -> Reply {
        if c.kind != CommandKind::SetController.code() {
            return Reply::IGNORED;
        }
        match decode_name(&c.name).and_then(|n| (!n.is_empty()).then(|| encode_name::<16>(n))) {
            Some(Some(name)) => {
                self.selected = name;
                // A torque of the previous controller must not be held over.
                self.torque = None;
                self.command_fault = false;
                Reply::DONE
            }
            _ => {
                self.refused_commands += 1;
                self.command_fault = true;
                Reply::of(CommandResult::InvalidValue)
            }
        }
    }

    /// A `JointState` seen at `now_ns`; returns the command of the previous
    /// cycle when that one was still open (its controller never came).
    ///
    /// A state of a lower cycle number but a later cycle start is a
    /// restarted can-io counting from 0 again: a new schedule, taken, with
    /// the torque of the old one dropped.
    pub fn on_state(&mut self, state: JointState, now_ns: u64) -> Option<DriveCommand> {
        if let Some((old, _)) = &self.state {
            let restarted = state.header.cycle < old.header.cycle
                && state.header.cycle_start_ns > old.header.cycle_start_ns;
            if restarted {
                self.state = None;
                self.torque = None;
                self.rendered = true;
            } else if state.header.cycle <= old.header.cycle {
                return None;
            }
        }
        let late = if self.rendered {
            None
        } else {
            Some(self.without_this_cycle())
        };
        self.state = Some((state, now_ns));
        self.rendered = false;
        late
    }

    /// A torque sample; returns the cycle's command when it is the selected
    /// controller's torque of the open cycle.
    pub fn on_torque(&mut self, t: InteractionTorque) -> Option<DriveCommand> {
        if t.controller != self.selected {
            return None;
        }
        self.torque = Some(t);
        let (state, _) = self.state.as_ref()?;
        if self.rendered || t.header.cycle != state.header.cycle {
            return None;
        }
        let state = *state;
        self.rendered = true;
        self.render(Rendered::Controller, &state, Some(&t))
    }

    /// The open cycle's command once its deadline has passed at `now_ns`.
    pub fn on_time(&mut self, now_ns: u64) -> Option<DriveCommand> {
        let (_, seen) = self.state.as_ref()?;
        if self.rendered || now_ns < seen + CONTROLLER_DEADLINE_NS {
            return None;
        }
        Some(self.without_this_cycle())
    }

    /// ns until the open cycle's deadline (None when no cycle is open).
    pub fn until_deadline_ns(&self, now_ns: u64) -> Option<u64> {
        let (_, seen) = self.state.as_ref()?;
        (!self.rendered).then(|| (seen + CONTROLLER_DEADLINE_NS).saturating_sub(now_ns))
    }

    fn without_this_cycle(&mut self) -> DriveCommand {
        let (state, _) = self.state.expect("called with an open cycle");
        self.rendered = true;
        self.misses += 1;
        let previous = self
            .torque
            .filter(|t| t.header.cycle + 1 == state.header.cycle);
        match previous {
            Some(mut t) => {
                // The command belongs to this cycle; the controller slot stays empty.
                t.header = state.header;
                self.render(Rendered::Held, &state, Some(&t))
            }
            None => self.render(Rendered::Degraded, &state, None),
        }
        .expect("render always returns a command")
    }

    fn render(
        &mut self,
        how: Rendered,
        state: &JointState,
        torque: Option<&InteractionTorque>,
    ) -> Option<DriveCommand> {
        self.cycles += 1;
        self.degraded += u64::from(how == Rendered::Degraded);
        self.last = Some(how);
        Some(match torque {
            Some(t) => self.stage.step(state, t),
            None => self.stage.step_without_controller(state),
        })
    }

    /// The loop body: takes every queued `JointState` and torque, and
    /// publishes each cycle's command stamped [`Stage::Wecc`]. Returns how
    /// many were published and the newest one's latency from its cycle start, ns.
    pub fn run_once(&mut self, ports: &Ports, clock: impl Fn() -> u64) -> (u32, Option<u64>) {
        let mut n = 0;
        let mut latency = None;
        let publish = |c: Option<DriveCommand>, n: &mut u32, latency: &mut Option<u64>| {
            if let Some(mut c) = c {
                let now = clock();
                c.header.stamp(Stage::Wecc, now);
                if ports.drive.publish(c).is_ok() {
                    *n += 1;
                    *latency = Some(now.saturating_sub(c.header.cycle_start_ns));
                }
            }
        };
        while let Some(s) = ports.joint_state.next() {
            let c = self.on_state(s, clock());
            publish(c, &mut n, &mut latency);
        }
        while let Some(t) = ports.torque.next() {
            let c = self.on_torque(t);
            publish(c, &mut n, &mut latency);
        }
        let c = self.on_time(clock());
        publish(c, &mut n, &mut latency);
        (n, latency)
    }

    pub fn fill_status(&self, s: &mut Status) {
        s.cycles = self.cycles;
        s.controller_misses = self.misses;
        s.degraded_cycles = self.degraded;
        s.detail.controller = self.selected;
        s.rejected_inputs = self.stage.rejected_inputs() + self.refused_commands;
        let degraded = self.last == Some(Rendered::Degraded);
        s.faults = (if self.command_fault {
            fault::BAD_INPUT
        } else {
            0
        }) | (if degraded { fault::UPSTREAM_SILENT } else { 0 });
    }
}

/// Between cycles wecc also polls `joint_state` this often: a cycle whose
/// controller is gone must still be noticed and rendered.
pub const POLL: Duration = Duration::from_millis(1);

/// The shortest wait on the controller's torque: below this the wait is
/// not worth a wake-up, the deadline is checked at the next poll.
const MIN_WAIT: Duration = Duration::from_micros(50);

/// The service: the step and its ports.
pub struct Wecc {
    pub wecc: WeccService,
    pub ports: Ports,
}

impl Service for Wecc {
    const NAME: &'static str = "wecc";
    const ID: ServiceId = ServiceId::Wecc;

    fn create(shell: &Shell, _options: &ExtraArgs) -> Result<Self, String> {
        let stage = stage_from_config(&shell.config).map_err(|e| format!("wecc: {e}"))?;
        let ports = Ports::open(&shell.ipc).map_err(|e| format!("wecc: {e}"))?;
        Ok(Wecc {
            wecc: WeccService::new(stage),
            ports,
        })
    }

    /// On the controller's torque, until the open cycle's deadline, and at
    /// most [`POLL`].
    fn wait(&mut self) {
        let wait = self
            .wecc
            .until_deadline_ns(monotonic_ns())
            .map(|ns| Duration::from_nanos(ns).max(MIN_WAIT))
            .unwrap_or(POLL)
            .min(POLL);
        self.ports.torque.wait(wait);
    }

    fn on_command(&mut self, c: &OperatorCommand) -> Reply {
        self.wecc.on_command(c)
    }

    fn step(&mut self, _now_ns: u64, latency: &mut LatencyHistogram) -> Option<ServiceState> {
        let (n, newest) = self.wecc.run_once(&self.ports, monotonic_ns);
        if let Some(ns) = newest {
            latency.record_ns(ns);
        }
        (n > 0).then_some(match self.wecc.last_rendered() {
            Some(Rendered::Degraded) => ServiceState::Degraded,
            _ => ServiceState::Active,
        })
    }

    fn fill_status(&self, s: &mut Status) {
        self.wecc.fill_status(s);
    }
}

#[cfg(test)]
mod config_tests {
    use super::*;

    #[test]
    fn the_embedded_config_makes_valid_wecc_parameters_and_stage() {
        let c = Config::embedded();
        gravity_model(&c).validate().unwrap();
        wecc_params(&c).validate().unwrap();
        let w = wecc_params(&c);
        assert_eq!(
            w.pd[Joint::LeftAnkle.index()].kp_pct_per_nm,
            c.wecc.pd.kp_pct_per_nm.ankle
        );
        assert_eq!(w.max_duty_pct, c.safety.max_duty_pct);
        stage_from_config(&c).unwrap();
    }
}
