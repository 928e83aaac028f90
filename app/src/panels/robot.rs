//! Robot panel: the model, where its pose comes from, the connection and safety state.

use super::{row_ui, Panel};
use crate::state::WorkbenchState;

/// Robot panel.
#[derive(Default)]
pub struct RobotPanel;

impl Panel for RobotPanel {
    fn title(&self) -> &'static str {
        "Robot"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let Some(r) = state.robot.as_ref() else {
            ui.label("no robot model loaded (the NAO URDF did not load)");
            return;
        };
        egui::Grid::new("robot_grid").num_columns(2).show(ui, |ui| {
            row_ui(ui, "model", r.model_name.as_str());
            row_ui(ui, "joints", r.joint_names.len().to_string());
            row_ui(ui, "mass", format!("{:.3} kg", r.mass_kg));
            row_ui(ui, "height", format!("{:.3} m", r.height_m));
            row_ui(ui, "pose", r.pose_source);
            row_ui(ui, "backend", "none running (sim / LoLA)");
        });
        egui::CollapsingHeader::new("joint positions")
            .default_open(false)
            .show(ui, |ui| {
                egui::Grid::new("robot_joints")
                    .num_columns(2)
                    .show(ui, |ui| {
                        for (name, q) in r.joint_names.iter().zip(&r.q) {
                            row_ui(ui, name, format!("{:+.3} rad", q));
                        }
                    });
            });
    }
}
