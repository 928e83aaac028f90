//! Robot panel: the backend (simulated NAO, LoLA socket, mock LoLA, or a remote robot's own
//! loop reached over its remote channel) with start/stop, the
//! connection state, stiffness on/off, the emergency stop (button and the `E` key, handled
//! by the app), safety state and events, the model and where the drawn pose comes from.

use mimic_core::robot::safety::SafetyMode;
use mimic_core::runtime::OperatorRequest;

use super::{row_ui, Panel};
use crate::control::{Backend, LinkState, LoopTarget};
use crate::state::WorkbenchState;
use crate::theme;

/// Robot panel.
pub struct RobotPanel {
    lola_path: String,
    remote_addr: String,
}

impl Default for RobotPanel {
    fn default() -> Self {
        RobotPanel {
            lola_path: String::new(),
            remote_addr: format!(
                "127.0.0.1:{}",
                mimic_core::runtime::remote::DEFAULT_REMOTE_PORT
            ),
        }
    }
}

/// Labels tests find.
pub const START_LABEL: &str = "Start loop";
pub const STOP_LABEL: &str = "Stop loop";
pub const ESTOP_LABEL: &str = "EMERGENCY STOP (E)";

fn mode_name(m: SafetyMode) -> &'static str {
    match m {
        SafetyMode::Tracking => "tracking",
        SafetyMode::DropoutHold => "input dropout: holding",
        SafetyMode::BlendToStand => "input dropout: to stand",
        SafetyMode::SafeStand => "safe stand",
        SafetyMode::Recovering => "recovering",
        SafetyMode::Fallen => "FALLEN",
    }
}

impl RobotPanel {
    fn backend_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let running = state.control.is_some();
        ui.horizontal(|ui| {
            ui.add_enabled_ui(!running, |ui| {
                let b = &mut state.backend_choice;
                ui.selectable_value(b, LoopTarget::Local(Backend::Sim), "sim");
                if ui
                    .selectable_label(matches!(b, LoopTarget::Local(Backend::Lola(_))), "LoLA")
                    .clicked()
                {
                    *b = LoopTarget::Local(Backend::Lola(None));
                }
                ui.selectable_value(b, LoopTarget::Local(Backend::MockLola), "mock LoLA");
                if ui
                    .selectable_label(matches!(b, LoopTarget::Remote(_)), "remote")
                    .on_hover_text(
                        "watch and steer the robot's own loop (mimic run --remote \
                         IP:PORT?from=THIS_PC on the robot): its telemetry, stiffness, \
                         emergency stop and live parameters; the robot imitates its own source",
                    )
                    .clicked()
                {
                    if let Ok(a) = self.remote_addr.trim().parse() {
                        *b = LoopTarget::Remote(a);
                    } else {
                        *b = LoopTarget::Remote(std::net::SocketAddr::from((
                            [127, 0, 0, 1],
                            mimic_core::runtime::remote::DEFAULT_REMOTE_PORT,
                        )));
                    }
                }
            });
        });
        if let (LoopTarget::Remote(addr), false) = (&mut state.backend_choice, running) {
            ui.horizontal(|ui| {
                let l = ui.label("robot");
                let r = ui
                    .add(
                        egui::TextEdit::singleline(&mut self.remote_addr)
                            .hint_text("IP:PORT of its --remote")
                            .desired_width(150.0),
                    )
                    .labelled_by(l.id);
                match self.remote_addr.trim().parse() {
                    Ok(a) if r.changed() => *addr = a,
                    Ok(_) => {}
                    Err(_) => {
                        ui.colored_label(theme::ERROR, "not IP:PORT");
                    }
                }
            });
        }
        if let LoopTarget::Local(Backend::Lola(path)) = &mut state.backend_choice {
            if !running {
                ui.horizontal(|ui| {
                    let l = ui.label("socket");
                    let r = ui
                        .add(
                            egui::TextEdit::singleline(&mut self.lola_path)
                                .hint_text("default: /tmp/robocup")
                                .desired_width(150.0),
                        )
                        .labelled_by(l.id);
                    if r.changed() {
                        *path = (!self.lola_path.trim().is_empty())
                            .then(|| self.lola_path.trim().into());
                    }
                });
            }
        }
        ui.horizontal(|ui| {
            if running {
                if ui.button(STOP_LABEL).clicked() {
                    state.stop_loop();
                }
            } else if ui.button(START_LABEL).clicked() {
                let b = state.backend_choice.clone();
                if let Err(e) = state.start_loop(b) {
                    state.loop_view.error = Some(e.to_string());
                }
            }
            let (text, color) = match state.control.as_ref().map(|c| &c.link) {
                None => ("not running".to_owned(), theme::TEXT_DIM),
                Some(LinkState::Connecting) => ("connecting...".to_owned(), theme::TEXT_DIM),
                Some(LinkState::Running) => ("running".to_owned(), theme::OK),
                Some(LinkState::Stopped) => ("stopped".to_owned(), theme::TEXT_DIM),
                Some(LinkState::Failed(e)) => (format!("failed: {e}"), theme::ERROR),
            };
            ui.colored_label(color, text);
            if let Some(silent) = state.control.as_ref().and_then(|c| c.remote_silence_s()) {
                if silent > 0.5 {
                    ui.colored_label(theme::ERROR, format!("robot silent for {silent:.1} s"));
                }
            }
        });
        if state.control.is_none() {
            if let Some(e) = state.loop_view.error.as_ref() {
                ui.colored_label(theme::ERROR, e);
            }
        }
    }

    fn safety_ui(ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let running = state.control.is_some();
        ui.add_enabled_ui(running, |ui| {
            ui.horizontal(|ui| {
                let mut on = state.loop_view.stiffness_requested;
                if ui.checkbox(&mut on, "stiffness").changed() {
                    state.operator_request(if on {
                        OperatorRequest::StiffnessOn
                    } else {
                        OperatorRequest::StiffnessOff
                    });
                }
                if ui.button("reset fall").clicked() {
                    state.operator_request(OperatorRequest::ResetFall);
                }
            });
            let estop = egui::Button::new(
                egui::RichText::new(ESTOP_LABEL)
                    .strong()
                    .color(egui::Color32::WHITE),
            )
            .fill(theme::ESTOP);
            if ui.add(estop).clicked() {
                state.operator_request(OperatorRequest::EmergencyStop);
            }
            if state.loop_view.emergency_stop && ui.button("clear emergency stop").clicked() {
                state.operator_request(OperatorRequest::ClearEmergencyStop);
            }
        });
        let v = &state.loop_view;
        egui::Grid::new("robot_loop_grid")
            .num_columns(2)
            .show(ui, |ui| {
                match v.latest.as_ref() {
                    Some(t) => {
                        row_ui(ui, "tick", format!("{} ({:.2} s)", t.tick, t.time_s));
                        row_ui(ui, "safety", mode_name(t.safety.mode));
                        row_ui(
                            ui,
                            "stiffness",
                            format!(
                                "{:?}, scale {:.2}, max {:.2}",
                                t.safety.power, t.safety.stiffness_scale, t.stiffness_max
                            ),
                        );
                        row_ui(ui, "input", if t.input_fresh { "fresh" } else { "stale" });
                        let primitive = if t.primitive.valid {
                            let name = state
                                .database
                                .as_ref()
                                .and_then(|d| d.primitives().get(t.primitive.primitive))
                                .map_or("?", |p| p.name());
                            format!("{}: {name}, state {}", t.mode.name(), t.primitive.state)
                        } else {
                            t.mode.name().to_owned()
                        };
                        row_ui(ui, "mode", primitive);
                        if t.mode == mimic_core::runtime::Mode::Predict {
                            row_ui(ui, "recognition", recognition_text(t));
                        }
                        row_ui(ui, "human stance", t.stance.name());
                        if t.emergency_stopped {
                            ui.colored_label(theme::ERROR, "EMERGENCY STOP");
                            ui.label("latched");
                            ui.end_row();
                        }
                    }
                    None => row_ui(ui, "loop", "no tick yet"),
                }
                if let Some(c) = state.control.as_ref() {
                    row_ui(
                        ui,
                        "telemetry",
                        format!("{} received, {} dropped", v.received, c.dropped()),
                    );
                }
            });
        egui::CollapsingHeader::new(format!("safety events ({})", v.events.len()))
            .id_salt("safety_events")
            .default_open(false)
            .show(ui, |ui| {
                if v.events.is_empty() {
                    ui.label(egui::RichText::new("none").color(theme::TEXT_DIM));
                }
                for (t, text) in v.events.iter().rev().take(12) {
                    ui.label(egui::RichText::new(format!("{t:7.2} s  {text}")).small());
                }
            });
    }
}

impl RobotPanel {
    /// The robot the 3D view shows: NAO (the control loop's) or a shipped humanoid URDF,
    /// retargeted from the clip with its automatic mapping.
    fn model_picker_ui(ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let current = state.viewed_robot.as_ref().and_then(|v| v.path.clone());
        let label = |p: &Option<std::path::PathBuf>| match p {
            None => "NAO V50 (the control loop's robot)".to_owned(),
            Some(p) => p.file_stem().map_or_else(
                || p.display().to_string(),
                |s| s.to_string_lossy().into_owned(),
            ),
        };
        let mut chosen: Option<Option<std::path::PathBuf>> = None;
        ui.horizontal(|ui| {
            let name = ui.label("robot model");
            egui::ComboBox::from_id_salt("robot_model")
                .selected_text(label(&current))
                .show_ui(ui, |ui| {
                    let mut options = vec![None];
                    options.extend(crate::analysis::shipped_robots().into_iter().map(Some));
                    for o in options {
                        let selected = o == current;
                        if ui.selectable_label(selected, label(&o)).clicked() && !selected {
                            chosen = Some(o);
                        }
                    }
                })
                .response
                .labelled_by(name.id);
        });
        if let Some(p) = chosen {
            state.set_viewed_robot(p.as_deref());
        }
        if !state.viewing_loop_robot() {
            ui.label("kinematic retargeting of the clip (the control loop drives the NAO)");
        }
        if let Some(e) = &state.viewed_robot_error {
            ui.colored_label(ui.visuals().error_fg_color, e);
        }
    }
}

impl Panel for RobotPanel {
    fn title(&self) -> &'static str {
        "Robot"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        self.backend_ui(ui, state);
        Self::safety_ui(ui, state);
        ui.separator();
        Self::model_picker_ui(ui, state);
        let Some(r) = state.robot.as_ref() else {
            ui.label("no robot model loaded (the NAO URDF did not load)");
            return;
        };
        egui::Grid::new("robot_grid").num_columns(2).show(ui, |ui| {
            row_ui(ui, "model", r.model_name.as_str());
            row_ui(
                ui,
                "joints / mass",
                format!("{} / {:.3} kg", r.joint_names.len(), r.mass_kg),
            );
            row_ui(ui, "pose", r.pose_source.label());
            if let Some(v) = state.viewed_robot.as_ref() {
                row_ui(ui, "mapping", v.mapping_name.as_str());
                let m = &v.mapping;
                let has = |b: bool, what: &str| {
                    if b {
                        what.to_owned()
                    } else {
                        format!("no {what}")
                    }
                };
                row_ui(
                    ui,
                    "body",
                    format!(
                        "2 legs, {}, {}, {}",
                        has(m.arms.is_some(), "arms"),
                        has(m.head.is_some(), "head joint"),
                        has(m.chest.is_some(), "waist")
                    ),
                );
                for w in &v.warnings {
                    ui.label(
                        egui::RichText::new(w)
                            .small()
                            .color(ui.visuals().warn_fg_color),
                    );
                    ui.end_row();
                }
            }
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

/// The recognition line of predict mode: the recognised primitive's margin and whether the
/// predictions are set aside.
fn recognition_text(t: &crate::control::Telemetry) -> String {
    let margin = super::recognition_text(t.primitive.recognition);
    if t.prediction_unrecognised {
        format!("{margin}: no primitive explains the motion, direct reference")
    } else if t.prediction_fallback {
        format!("{margin}: predictions contradicted, direct reference")
    } else {
        margin
    }
}
