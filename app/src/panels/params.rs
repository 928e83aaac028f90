//! Parameter panel: stance-estimator thresholds (applied live: the observed stance
//! track is recomputed on every edit), reset to defaults. Balance and retargeting gains
//! (preview length, K_p, K_c, CLIK damping) appear when a control loop runs.

use mimic_core::mocap::stance::StanceParams;

use super::Panel;
use crate::state::WorkbenchState;

/// Parameter panel.
#[derive(Default)]
pub struct ParamsPanel;

fn param_ui(
    ui: &mut egui::Ui,
    label: &str,
    value: &mut f64,
    range: std::ops::RangeInclusive<f64>,
    unit: &str,
) -> bool {
    let name = ui.label(label);
    let r = ui
        .add(
            egui::Slider::new(value, range)
                .suffix(format!(" {unit}"))
                .max_decimals(3),
        )
        .labelled_by(name.id);
    ui.end_row();
    r.changed()
}

impl ParamsPanel {
    /// The stance section; true when something changed.
    pub fn stance_ui(ui: &mut egui::Ui, p: &mut StanceParams) -> bool {
        let mut changed = false;
        egui::Grid::new("stance_params")
            .num_columns(2)
            .show(ui, |ui| {
                changed |= param_ui(
                    ui,
                    "height threshold",
                    &mut p.height_threshold_m,
                    0.0..=0.2,
                    "m",
                );
                changed |= param_ui(
                    ui,
                    "max support height",
                    &mut p.max_support_height_m,
                    0.0..=0.3,
                    "m",
                );
                changed |= param_ui(
                    ui,
                    "speed threshold",
                    &mut p.speed_threshold_m_s,
                    0.05..=2.0,
                    "m/s",
                );
                changed |= param_ui(
                    ui,
                    "lift speed",
                    &mut p.lift_speed_threshold_m_s,
                    0.05..=3.0,
                    "m/s",
                );
                changed |= param_ui(ui, "min still time", &mut p.min_still_s, 0.0..=0.3, "s");
                changed |= param_ui(ui, "speed window", &mut p.speed_window_s, 0.005..=0.2, "s");
            });
        if p.lift_speed_threshold_m_s < p.speed_threshold_m_s {
            p.lift_speed_threshold_m_s = p.speed_threshold_m_s;
        }
        changed
    }
}

impl Panel for ParamsPanel {
    fn title(&self) -> &'static str {
        "Parameters"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        ui.label(egui::RichText::new("Stance estimation").strong());
        let changed = Self::stance_ui(ui, &mut state.params.stance);
        if changed {
            state.apply_params();
        }
        ui.horizontal(|ui| {
            if ui.button("Reset to defaults").clicked() {
                state.params.reset_to_defaults();
                state.apply_params();
            }
        });
        ui.separator();
        ui.label(egui::RichText::new("Balance and retargeting").strong());
        ui.label(
            egui::RichText::new("no control loop running: preview length, K_p, K_c and CLIK damping are edited here once one runs")
                .color(crate::theme::TEXT_DIM)
                .small(),
        );
    }
}
