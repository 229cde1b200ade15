//! The Foxglove live stream (to be filled).
use tandem_contract::sample::{DriveCommand, InteractionTorque, JointState, Status, TeacherAngles};

use crate::api::App;

pub struct Stream;

impl Stream {
    pub fn start(_app: &std::sync::Arc<App>) -> Result<Option<Stream>, String> {
        Ok(None)
    }
    pub fn addr(&self) -> String {
        String::new()
    }
    pub fn state(&self, _s: &JointState) {}
    pub fn teacher(&self, _s: &TeacherAngles) {}
    pub fn torque(&self, _s: &InteractionTorque) {}
    pub fn command(&self, _s: &DriveCommand) {}
    pub fn status(&self, _s: &Status) {}
    pub fn stop(self) {}
}
