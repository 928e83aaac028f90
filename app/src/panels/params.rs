//! Parameter panel: the runtime parameter snapshot, edited live. Every change is checked
//! ([`RuntimeParams::validate`]) and, when valid, applied at once: the observed stance track
//! is recomputed (stance thresholds) and the snapshot goes to the running control loop,
//! which uses it from its next tick. Sections: the mode (the source paper's three switches:
//! direct, predict, reproduce a chosen primitive at a chosen speed; the last two need the
//! primitive database), stance estimation, balance (preview length, feedback gains K_p and
//! K_c, ZMP filter cut-off, the balance stage in the loop), retargeting (CLIK damping and
//! task weights), imitation (gain, stiffness). "Reset to defaults" restores the defaults
//! of the robot the buffer is layered for; "Save to session" writes the session's
//! `params.toml` (only when pressed).

use mimic_core::mocap::stance::StanceParams;
use mimic_core::primitives::{PrimitiveDatabase, PrimitiveModel};
use mimic_core::runtime::{Mode, RuntimeParams};

use super::Panel;
use crate::state::WorkbenchState;
use crate::theme;

/// Parameter panel.
#[derive(Default)]
pub struct ParamsPanel;

/// Accessibility labels of the sliders tests drive.
pub const K_P_LABEL: &str = "K_p (ZMP gain)";
pub const K_C_LABEL: &str = "K_c (CoM gain)";
/// Label of the recognition-floor slider.
pub const RECOGNITION_FLOOR_LABEL: &str = "recognition floor";
/// Label of the standing ZMP-gain slider.
pub const K_P_STANDING_LABEL: &str = "K_p standing";
/// Label of the standing CoM-gain slider.
pub const K_C_STANDING_LABEL: &str = "K_c standing";
pub const IMITATION_GAIN_LABEL: &str = "imitation gain";
pub const SAVE_LABEL: &str = "Save to session";
pub const KINEMATIC_ONLY_LABEL: &str = "kinematic only (no balance)";
/// Labels of the mode buttons (the mode's name).
pub const MODE_LABELS: [(&str, Mode); 3] = [
    ("direct", Mode::Direct),
    ("predict", Mode::Predict),
    ("reproduce", Mode::Reproduce),
];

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
                .suffix(if unit.is_empty() {
                    String::new()
                } else {
                    format!(" {unit}")
                })
                .max_decimals(3),
        )
        .labelled_by(name.id);
    ui.end_row();
    r.changed()
}

fn log_param_ui(
    ui: &mut egui::Ui,
    label: &str,
    value: &mut f64,
    range: std::ops::RangeInclusive<f64>,
) -> bool {
    let name = ui.label(label);
    let r = ui
        .add(
            egui::Slider::new(value, range)
                .logarithmic(true)
                .max_decimals(3),
        )
        .labelled_by(name.id);
    ui.end_row();
    r.changed()
}

fn section_ui(ui: &mut egui::Ui, title: &str) {
    ui.add_space(theme::ITEM_SPACING * 0.5);
    ui.label(egui::RichText::new(title).strong());
}

impl ParamsPanel {
    /// The mode section (`database`: the primitives predict and reproduce use, when one is
    /// loaded); true when something changed.
    pub fn mode_ui(
        ui: &mut egui::Ui,
        p: &mut RuntimeParams,
        database: Option<&PrimitiveDatabase>,
    ) -> bool {
        let primitives = database.map_or(&[][..], PrimitiveDatabase::primitives);
        let mut changed = false;
        let current = p.mode.unwrap_or_default();
        ui.horizontal(|ui| {
            for (label, mode) in MODE_LABELS {
                let needs_db = mode != Mode::Direct;
                let r = ui
                    .add_enabled(
                        !needs_db || !primitives.is_empty(),
                        egui::Button::selectable(current == mode, label),
                    )
                    .on_disabled_hover_text("needs a primitive database (none loaded)");
                if r.clicked() && current != mode {
                    p.mode = Some(mode);
                    changed = true;
                }
            }
        });
        if current == Mode::Reproduce {
            egui::Grid::new("reproduce_params")
                .num_columns(2)
                .show(ui, |ui| {
                    let name = ui.label("primitive");
                    let shown = primitives
                        .get(p.reproduce_primitive)
                        .map_or("?", PrimitiveModel::name);
                    egui::ComboBox::from_id_salt("reproduce_primitive")
                        .selected_text(shown)
                        .show_ui(ui, |ui| {
                            for (i, n) in primitives.iter().enumerate() {
                                changed |= ui
                                    .selectable_value(&mut p.reproduce_primitive, i, n.name())
                                    .changed();
                            }
                        })
                        .response
                        .labelled_by(name.id);
                    ui.end_row();
                    changed |= param_ui(ui, "speed", &mut p.reproduce_speed, 0.1..=3.0, "×");
                });
        }
        if current == Mode::Predict {
            egui::Grid::new("predict_params")
                .num_columns(2)
                .show(ui, |ui| {
                    changed |= param_ui(ui, "support lead", &mut p.predict_lead_s, 0.0..=2.0, "s");
                });
        }
        changed
    }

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

    /// Balance, retargeting and imitation sections; true when something changed.
    pub fn runtime_ui(ui: &mut egui::Ui, p: &mut RuntimeParams) -> bool {
        let mut changed = false;
        section_ui(ui, "Balance");
        egui::Grid::new("balance_params")
            .num_columns(2)
            .show(ui, |ui| {
                let b = &mut p.balance;
                changed |= param_ui(
                    ui,
                    "preview length",
                    &mut b.preview.preview_s,
                    0.1..=2.5,
                    "s",
                );
                changed |= param_ui(ui, K_P_LABEL, &mut b.feedback.k_p_per_s, 0.0..=10.0, "1/s");
                changed |= param_ui(ui, K_C_LABEL, &mut b.feedback.k_c_per_s, 0.0..=20.0, "1/s");
                changed |= param_ui(
                    ui,
                    K_P_STANDING_LABEL,
                    &mut b.feedback.standing_k_p_per_s,
                    0.0..=10.0,
                    "1/s",
                );
                changed |= param_ui(
                    ui,
                    K_C_STANDING_LABEL,
                    &mut b.feedback.standing_k_c_per_s,
                    0.0..=20.0,
                    "1/s",
                );
                changed |= param_ui(
                    ui,
                    "ZMP filter cut-off",
                    &mut b.zmp_filter.cutoff_hz,
                    0.5..=45.0,
                    "Hz",
                );
            });
        changed |= ui
            .checkbox(&mut p.kinematic_only, KINEMATIC_ONLY_LABEL)
            .on_hover_text(
                "Expert option: send the mapped pose without the balance stage (a robot hanging \
                 in a harness). Off by default: ZMP preview control, CoM-ZMP feedback and PSEM \
                 balance the robot in every mode. Read when the loop starts.",
            )
            .changed();
        section_ui(ui, "Retargeting (CLIK)");
        egui::Grid::new("clik_params")
            .num_columns(2)
            .show(ui, |ui| {
                let r = &mut p.retarget;
                changed |= param_ui(
                    ui,
                    "damping max (lambda)",
                    &mut r.damping_max,
                    0.0..=0.3,
                    "",
                );
                changed |= param_ui(
                    ui,
                    "damping onset (sigma)",
                    &mut r.singular_threshold,
                    0.001..=0.2,
                    "",
                );
                changed |= log_param_ui(ui, "weight: feet", &mut r.feet_weight, 0.05..=20.0);
                changed |= log_param_ui(ui, "weight: torso", &mut r.torso_weight, 0.05..=20.0);
                changed |= log_param_ui(ui, "weight: hands", &mut r.hands_weight, 0.05..=20.0);
                changed |= log_param_ui(ui, "weight: head", &mut r.head_weight, 0.05..=20.0);
            });
        section_ui(ui, "Imitation");
        egui::Grid::new("imitation_params")
            .num_columns(2)
            .show(ui, |ui| {
                changed |= param_ui(
                    ui,
                    IMITATION_GAIN_LABEL,
                    &mut p.imitation_gain,
                    0.0..=1.0,
                    "",
                );
                changed |= param_ui(
                    ui,
                    "command stiffness",
                    &mut p.command_stiffness,
                    0.0..=1.0,
                    "",
                );
            });
        section_ui(ui, "Prediction check");
        egui::Grid::new("prediction_check_params")
            .num_columns(2)
            .show(ui, |ui| {
                let c = &mut p.prediction_check;
                changed |= ui
                    .checkbox(&mut c.enabled, "set wrong predictions aside")
                    .changed();
                ui.end_row();
                changed |= param_ui(ui, "lift tolerance", &mut c.tolerance_s, 0.0..=1.0, "s");
                changed |= param_ui(ui, "fall-back hold", &mut c.hold_s, 0.0..=5.0, "s");
                changed |= param_ui(
                    ui,
                    RECOGNITION_FLOOR_LABEL,
                    &mut c.min_recognition_margin_nats,
                    -30.0..=5.0,
                    "nats/frame",
                );
                changed |= param_ui(
                    ui,
                    "recognition hold",
                    &mut c.recognition_hold_s,
                    0.0..=3.0,
                    "s",
                );
            });
        changed
    }
}

impl Panel for ParamsPanel {
    fn title(&self) -> &'static str {
        "Parameters"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        ui.label(egui::RichText::new("Mode").strong());
        let mut changed = Self::mode_ui(ui, &mut state.params.edit, state.database.as_deref());
        section_ui(ui, "Stance estimation");
        changed |= Self::stance_ui(ui, &mut state.params.edit.stance);
        changed |= Self::runtime_ui(ui, &mut state.params.edit);
        if changed {
            state.apply_params();
        }
        ui.add_space(theme::ITEM_SPACING * 0.5);
        ui.horizontal(|ui| {
            if ui.button("Reset to defaults").clicked() {
                state.params.reset_to_defaults();
                state.apply_params();
            }
            let session = state.session_dir().is_some();
            let save = ui
                .add_enabled(session, egui::Button::new(SAVE_LABEL))
                .on_disabled_hover_text("open a session folder to save its parameters");
            if save.clicked() {
                let _ = state.save_params_to_session();
            }
        });
        if let Some(e) = state.params_error.as_ref() {
            ui.colored_label(theme::ERROR, format!("not applied: {e}"));
        }
        match state.save_status.as_ref() {
            Some(Ok(p)) => {
                ui.label(
                    egui::RichText::new(format!("saved {}", p.display()))
                        .color(theme::TEXT_DIM)
                        .small(),
                );
            }
            Some(Err(e)) => {
                ui.colored_label(theme::ERROR, e);
            }
            None => {}
        }
        let note = match state.control.as_ref() {
            Some(c) => format!(
                "applied live to the {} loop from its next tick",
                c.target.label()
            ),
            None => "no control loop running: edits apply to the next one started".to_owned(),
        };
        ui.label(egui::RichText::new(note).color(theme::TEXT_DIM).small());
    }
}
