//! `tandem gravity`: what the WECC's gravity compensation adds for a pose.
use clap::Args;
use tandem_config::Config;
use tandem_contract::codes::Stance;
use tandem_contract::{Joint, N_JOINTS};
use tandem_control::wecc::gravity_torques;

#[derive(Args)]
pub struct GravityArgs {
    /// Joint angles in degrees, RH,RK,RA,LH,LK,LA (flexion / dorsiflexion positive).
    #[arg(
        long,
        value_delimiter = ',',
        allow_negative_numbers = true,
        num_args = 1
    )]
    angles: Vec<f64>,
    /// Stance state: left, right, double or none.
    #[arg(long)]
    stance: String,
    /// Share of the load on the right leg in double stance, 0..1.
    #[arg(long, default_value_t = 0.5)]
    right_share: f64,
}

pub fn run(config: &Config, a: &GravityArgs) -> Result<(), String> {
    println!("{}", gravity_json(config, a)?);
    Ok(())
}

fn gravity_json(config: &Config, a: &GravityArgs) -> Result<String, String> {
    if a.angles.len() != N_JOINTS {
        return Err(format!(
            "--angles needs 6 comma-separated degrees RH,RK,RA,LH,LK,LA, got {}",
            a.angles.len()
        ));
    }
    if let Some(bad) = a.angles.iter().find(|v| !v.is_finite()) {
        return Err(format!("--angles contains {bad}; give finite degrees"));
    }
    let stance = Stance::from_name(&a.stance).ok_or_else(|| {
        format!(
            "--stance {:?} is not a stance; use left, right, double or none",
            a.stance
        )
    })?;
    if !(0.0..=1.0).contains(&a.right_share) {
        return Err(format!(
            "--right-share {} must lie in [0, 1] (0.5 = load split evenly)",
            a.right_share
        ));
    }
    let mut theta = [0.0; N_JOINTS];
    for (t, d) in theta.iter_mut().zip(&a.angles) {
        *t = d.to_radians();
    }
    let model = tandem_wecc::gravity_model(config);
    let tau = gravity_torques(&model, &theta, stance, a.right_share);
    let mut fields = serde_json::Map::new();
    fields.insert("stance".into(), stance.name().into());
    fields.insert("right_share".into(), a.right_share.into());
    let mut torques = serde_json::Map::new();
    for j in Joint::ALL {
        torques.insert(j.name().into(), tau[j.index()].into());
    }
    fields.insert("tau_gravity_nm".into(), torques.into());
    Ok(serde_json::Value::Object(fields).to_string())
}
