//! Conversions from the file's sections to the parameter types of the
//! control library (SI units).
use tandem_contract::{Joint, N_JOINTS};
use tandem_control::wecc::{
    FrictionParams, GravityModel, StanceParams, TorquePdParams, WeccParams,
};

use crate::Config;

/// Standard gravity, m/s².
pub const G_M_S2: f64 = 9.80665;

impl Config {
    /// The WECC's lumped-mass model of the fitted exoskeleton.
    pub fn gravity_model(&self) -> GravityModel {
        let e = &self.exoskeleton;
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

    /// Everything the WECC step needs.
    pub fn wecc_params(&self) -> WeccParams {
        let pd = &self.wecc.pd;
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
            gravity: self.gravity_model(),
            stance: StanceParams {
                on_threshold: self.wecc.stance.on_threshold,
                off_threshold: self.wecc.stance.off_threshold,
                min_hold_cycles: self.wecc.stance.min_hold_cycles,
            },
            pd: gains,
            max_duty_pct: self.safety.max_duty_pct,
            gravity_enabled: self.wecc.gravity_enabled,
        }
    }

    /// can-io's friction compensation per joint.
    pub fn friction_params(&self) -> [FrictionParams; N_JOINTS] {
        let f = &self.wecc.friction;
        Joint::ALL.map(|j| FrictionParams {
            viscous_pct_per_rad_s: f.viscous_pct_per_rad_s.get(j.kind()),
            coulomb_pct: f.coulomb_pct.get(j.kind()),
            smoothing_rad_s: f.smoothing_rad_s,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_embedded_config_makes_valid_control_parameters() {
        let c = Config::embedded();
        c.gravity_model().validate().unwrap();
        c.wecc_params().validate().unwrap();
        for f in c.friction_params() {
            f.validate().unwrap();
        }
        let w = c.wecc_params();
        assert_eq!(
            w.pd[Joint::LeftAnkle.index()].kp_pct_per_nm,
            c.wecc.pd.kp_pct_per_nm.ankle
        );
        assert_eq!(w.max_duty_pct, c.safety.max_duty_pct);
    }
}
