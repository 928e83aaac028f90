//! HMM inspector: what the primitive predictor makes of the clip at the playhead (from the
//! offline causal run of [`crate::analysis`]): primitive likelihoods as bars (the window
//! log-likelihoods, normalised over the primitives), the recognised primitive with its
//! current Viterbi state, phase and velocity factor, the transition matrix as a heatmap
//! (log scale), the learned state durations as a cycle strip coloured by each state's stance
//! (click a state to draw its mean pose as the ghost; click again for the current state),
//! and the GMR reproduction of one cycle (foot heights, mean ± sd) with the current phase.

use egui_plot::{Line, Plot, PlotPoint, VLine};
use mimic_core::mocap::stance::Stance;
use mimic_core::primitives::PrimitiveModel;

use super::Panel;
use crate::analysis::HmmAnalysis;
use crate::state::WorkbenchState;
use crate::theme;

/// Accessibility label of the transition heatmap (tests find it by this).
pub const HEATMAP_LABEL: &str = "transition matrix";
/// Accessibility label of the state strip.
pub const STATES_LABEL: &str = "state durations";

/// HMM inspector panel.
#[derive(Default)]
pub struct HmmPanel {
    /// Cached GMR plot series: (primitive, [left mean, right mean, left ± sd, right ± sd]).
    gmr_cache: Option<(usize, [Vec<PlotPoint>; 6])>,
}

/// Stance of a state: the mode of its discrete stance emission, else from the sign of
/// the mean feet heights.
pub fn state_stance(p: &PrimitiveModel, k: usize) -> Option<Stance> {
    let hmm = p.hmm();
    if let Some(d) = hmm.discrete() {
        return d.mode(k).and_then(|c| Stance::from_code(c as u8));
    }
    let set = p.meta().feature_set;
    let m = hmm.means().get(k)?;
    set.stance_index(m.len())
        .and_then(|i| m.get(i))
        .and_then(|v| Stance::from_code(v.round().clamp(0.0, 2.0) as u8))
}

/// Colour of a heatmap cell for a probability (log scale from 1e-4 to 1).
pub fn heat(p: f64) -> egui::Color32 {
    let x = if p <= 0.0 {
        0.0
    } else {
        ((p.log10() + 4.0) / 4.0).clamp(0.0, 1.0)
    } as f32;
    // Dark blue → teal → yellow.
    let stops = [
        (0.0, [20u8, 22, 40]),
        (0.45, [30, 110, 140]),
        (0.75, [90, 190, 120]),
        (1.0, [250, 230, 80]),
    ];
    let mut c = stops[0].1;
    for w in stops.windows(2) {
        let (a, ca) = w[0];
        let (b, cb) = w[1];
        if x >= a && x <= b {
            let t = (x - a) / (b - a);
            let mix = |u: u8, v: u8| (f32::from(u) + t * (f32::from(v) - f32::from(u))) as u8;
            c = [mix(ca[0], cb[0]), mix(ca[1], cb[1]), mix(ca[2], cb[2])];
        }
    }
    egui::Color32::from_rgb(c[0], c[1], c[2])
}

fn likelihoods_ui(ui: &mut egui::Ui, h: &HmmAnalysis, frame: &crate::analysis::FramePrediction) {
    let ll = &frame.log_likelihoods;
    let max = ll.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let weights: Vec<f64> = ll
        .iter()
        .map(|l| {
            if l.is_finite() && max.is_finite() {
                (l - max).exp()
            } else {
                0.0
            }
        })
        .collect();
    let total: f64 = weights.iter().sum();
    let row_h = 16.0;
    let name_w = 76.0;
    let (rect, _) = ui.allocate_exact_size(
        egui::vec2(ui.available_width(), row_h * ll.len() as f32),
        egui::Sense::hover(),
    );
    let painter = ui.painter_at(rect);
    for (i, (l, w)) in ll.iter().zip(&weights).enumerate() {
        let y = rect.top() + i as f32 * row_h;
        let name = h.names.get(i).map_or("?", String::as_str);
        let recognised = i == frame.primitive;
        painter.text(
            egui::pos2(rect.left(), y + row_h * 0.5),
            egui::Align2::LEFT_CENTER,
            name,
            egui::FontId::proportional(12.0),
            if recognised {
                egui::Color32::WHITE
            } else {
                theme::TEXT_DIM
            },
        );
        let bar_w = rect.width() - name_w - 64.0;
        let frac = if total > 0.0 { (w / total) as f32 } else { 0.0 };
        let bg = egui::Rect::from_min_size(
            egui::pos2(rect.left() + name_w, y + 3.0),
            egui::vec2(bar_w.max(10.0), row_h - 6.0),
        );
        painter.rect_filled(bg, 2.0, ui.visuals().extreme_bg_color);
        let fg = egui::Rect::from_min_size(bg.min, egui::vec2(bg.width() * frac, bg.height()));
        painter.rect_filled(
            fg,
            2.0,
            if recognised {
                theme::LIKELIHOOD_TOP
            } else {
                theme::LIKELIHOOD
            },
        );
        painter.text(
            egui::pos2(rect.right(), y + row_h * 0.5),
            egui::Align2::RIGHT_CENTER,
            if l.is_finite() {
                format!("{l:.0}")
            } else {
                "-inf".to_owned()
            },
            egui::FontId::monospace(11.0),
            theme::TEXT_DIM,
        );
    }
}

fn heatmap_ui(ui: &mut egui::Ui, p: &PrimitiveModel, current: Option<usize>) {
    let a = p.hmm().transitions();
    let n = a.nrows();
    let side = ui.available_width().min(170.0);
    let (rect, response) = ui.allocate_exact_size(egui::vec2(side, side), egui::Sense::hover());
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Image, true, HEATMAP_LABEL));
    if n == 0 {
        return;
    }
    let painter = ui.painter_at(rect);
    let cell = side / n as f32;
    let mut mesh = egui::Mesh::default();
    for i in 0..n {
        for j in 0..n {
            let v = a.get((i, j)).copied().unwrap_or(0.0);
            let r = egui::Rect::from_min_size(
                egui::pos2(rect.left() + j as f32 * cell, rect.top() + i as f32 * cell),
                egui::vec2(cell, cell),
            );
            mesh.add_colored_rect(r, heat(v));
        }
    }
    painter.add(egui::Shape::mesh(mesh));
    if let Some(k) = current.filter(|k| *k < n) {
        let r = egui::Rect::from_min_size(
            egui::pos2(rect.left(), rect.top() + k as f32 * cell),
            egui::vec2(side, cell),
        );
        painter.rect_stroke(
            r,
            0.0,
            egui::Stroke::new(1.0, theme::PLAYHEAD),
            egui::StrokeKind::Outside,
        );
    }
    if let Some(pos) = response.hover_pos() {
        let j = ((pos.x - rect.left()) / cell) as usize;
        let i = ((pos.y - rect.top()) / cell) as usize;
        if let Some(v) = a.get((i, j)) {
            response.on_hover_text(format!("P({i} -> {j}) = {v:.4} per frame"));
        }
    }
}

/// The learned cycle: one segment per state, width ∝ its duration, coloured by stance.
/// Returns a clicked state.
fn states_ui(
    ui: &mut egui::Ui,
    p: &PrimitiveModel,
    current: Option<usize>,
    selected: Option<usize>,
) -> Option<usize> {
    let d = &p.meta().state_duration_s;
    let total: f64 = d.iter().sum();
    let (rect, response) = ui.allocate_exact_size(
        egui::vec2(ui.available_width(), theme::BAND_HEIGHT + 14.0),
        egui::Sense::click(),
    );
    response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, STATES_LABEL));
    if total <= 0.0 {
        return None;
    }
    let painter = ui.painter_at(rect);
    let band = egui::Rect::from_min_size(rect.min, egui::vec2(rect.width(), theme::BAND_HEIGHT));
    let mut x = band.left();
    let mut clicked = None;
    let click = response
        .clicked()
        .then(|| response.interact_pointer_pos())
        .flatten();
    for (k, dk) in d.iter().enumerate() {
        let w = (dk / total) as f32 * band.width();
        let r = egui::Rect::from_min_size(egui::pos2(x, band.top()), egui::vec2(w, band.height()));
        let color = state_stance(p, k).map_or(theme::TEXT_DIM, theme::stance_color);
        painter.rect_filled(r.shrink2(egui::vec2(0.5, 0.0)), 0.0, color);
        if Some(k) == current {
            painter.rect_stroke(
                r,
                0.0,
                egui::Stroke::new(2.0, theme::PLAYHEAD),
                egui::StrokeKind::Inside,
            );
        }
        if Some(k) == selected {
            painter.rect_stroke(
                r,
                0.0,
                egui::Stroke::new(2.0, egui::Color32::WHITE),
                egui::StrokeKind::Inside,
            );
        }
        if click.is_some_and(|c| r.x_range().contains(c.x)) {
            clicked = Some(k);
        }
        x += w;
    }
    painter.text(
        egui::pos2(band.left(), band.bottom() + 1.0),
        egui::Align2::LEFT_TOP,
        format!("{} states, cycle {:.2} s", d.len(), total),
        egui::FontId::proportional(10.0),
        theme::TEXT_DIM,
    );
    if let Some(k) = current.and_then(|k| d.get(k).map(|v| (k, v))) {
        painter.text(
            egui::pos2(band.right(), band.bottom() + 1.0),
            egui::Align2::RIGHT_TOP,
            format!("state {} lasts {:.3} s", k.0, k.1),
            egui::FontId::proportional(10.0),
            theme::TEXT_DIM,
        );
    }
    clicked
}

impl HmmPanel {
    fn gmr_series(&mut self, h: &HmmAnalysis, primitive: usize) -> Option<&[Vec<PlotPoint>; 6]> {
        if self.gmr_cache.as_ref().map(|c| c.0) != Some(primitive) {
            let rep = h.reproductions.get(primitive)?.as_ref()?;
            let names = &rep.feature_names;
            // Metres (`walking`) or leg lengths (`walking-normalised`), as the model has them.
            let at = |base: &str| {
                names
                    .iter()
                    .position(|n| n == &format!("{base}_m") || n == &format!("{base}_leg"))
            };
            let li = at("lfoot_z")?;
            let ri = at("rfoot_z")?;
            let mut series: [Vec<PlotPoint>; 6] = Default::default();
            for (idx, (mean_s, band_s)) in [(li, (0usize, 2usize)), (ri, (1, 4))] {
                let means: Vec<PlotPoint> = rep
                    .times_s
                    .iter()
                    .zip(&rep.means)
                    .filter_map(|(t, m)| Some(PlotPoint::new(*t, *m.get(idx)?)))
                    .collect();
                let sds: Vec<f64> = rep
                    .sd
                    .iter()
                    .map(|s| s.get(idx).copied().unwrap_or(0.0))
                    .collect();
                let upper = means
                    .iter()
                    .zip(&sds)
                    .map(|(m, s)| PlotPoint::new(m.x, m.y + s))
                    .collect();
                let lower = means
                    .iter()
                    .zip(&sds)
                    .map(|(m, s)| PlotPoint::new(m.x, m.y - s))
                    .collect();
                series[mean_s] = means;
                series[band_s] = upper;
                series[band_s + 1] = lower;
            }
            self.gmr_cache = Some((primitive, series));
        }
        self.gmr_cache.as_ref().map(|c| &c.1)
    }
}

impl Panel for HmmPanel {
    fn title(&self) -> &'static str {
        "HMM inspector"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        self.inspector_ui(ui, state);
        ui.separator();
        learn_ui(ui, state);
    }
}

/// Accessibility label of the *learn this walk* button (tests find it by this).
pub const LEARN_LABEL: &str = "Learn this walk";

/// *Learn this walk*: the name, what it learns from, the button, and what was learned.
fn learn_ui(ui: &mut egui::Ui, state: &mut WorkbenchState) {
    ui.label(egui::RichText::new("A primitive of this person").strong());
    let source = state.walk_to_learn_description();
    ui.horizontal(|ui| {
        let l = ui.label("name");
        ui.text_edit_singleline(&mut state.learn.name)
            .labelled_by(l.id);
    });
    ui.label(
        egui::RichText::new(source.as_deref().unwrap_or("no clip or live stream"))
            .color(theme::TEXT_DIM)
            .small(),
    );
    ui.horizontal(|ui| {
        let busy = state.learn.busy();
        let can = !busy && source.is_some() && !state.learn.name.trim().is_empty();
        if ui
            .add_enabled(can, egui::Button::new(LEARN_LABEL))
            .clicked()
        {
            state.learn_this_walk();
        }
        if busy {
            ui.spinner();
            ui.label("learning...");
        }
        let saved = state.learn.learned.is_some() && state.learn.saved_to.is_none();
        if ui.add_enabled(saved, egui::Button::new("Save")).clicked() {
            let _ = state.save_learned_walk();
        }
    });
    if let Some(l) = state.learn.learned.as_ref() {
        let r = &l.report;
        ui.label(format!(
            "`{}`: {} cycles of {:.2} s, {} states, learned in {:.1} s from {}; in the \
             database (the control loop uses it from its next start)",
            l.model.name(),
            r.n_cycles,
            r.period_s,
            l.model.n_states(),
            r.learn_time_s,
            l.from
        ));
    }
    if let Some(p) = state.learn.saved_to.as_ref() {
        ui.label(format!("saved to {}", p.display()));
    }
    if let Some(e) = state.learn.error.as_ref() {
        ui.label(egui::RichText::new(e).color(theme::ERROR));
    }
}

impl HmmPanel {
    fn inspector_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let t = state.playback.t_s;
        let Some(h) = state.analysis.hmm.as_ref() else {
            if state.analysis_pending() {
                ui.label("running the primitive predictor over the clip...");
            } else {
                ui.label("no model loaded");
                let why = state
                    .analysis
                    .hmm_error
                    .as_deref()
                    .or(state.database_error.as_deref())
                    .unwrap_or("load a primitive database (assets/models/*.json)");
                ui.label(egui::RichText::new(why).color(theme::TEXT_DIM).small());
            }
            return;
        };
        let h = std::sync::Arc::clone(h);
        let Some(frame) = h.at(t) else {
            ui.label("no frame at the playhead");
            return;
        };
        ui.label(egui::RichText::new("Primitive likelihoods").strong());
        likelihoods_ui(ui, &h, frame);
        let primitive = state.hmm_primitive.unwrap_or(frame.primitive);
        let Some(p) = h.db.primitives().get(primitive) else {
            return;
        };
        let recognised = primitive == frame.primitive;
        let current = recognised.then_some(frame.state);
        egui::Grid::new("hmm_grid").num_columns(2).show(ui, |ui| {
            super::row_ui(
                ui,
                "recognised",
                h.names
                    .get(frame.primitive)
                    .map_or("?", String::as_str)
                    .to_owned(),
            );
            super::row_ui(
                ui,
                "Viterbi state",
                format!("{} of {}", frame.state, p.n_states()),
            );
            super::row_ui(
                ui,
                "phase",
                format!("{:.3} s of {:.3} s", frame.phase_s, p.period_s()),
            );
            super::row_ui(
                ui,
                "velocity factor",
                format!("{:.2}", frame.velocity_factor),
            );
            let mut recognition = super::recognition_text(frame.recognition);
            if let mimic_core::primitives::Recognition::Margin(m) = frame.recognition {
                let floor = state
                    .params
                    .applied
                    .prediction_check
                    .min_recognition_margin_nats;
                let verdict = if m >= floor {
                    "explained"
                } else {
                    "not explained: predictions set aside"
                };
                recognition.push_str(&format!(" (floor {floor:+.1}), {verdict}"));
            }
            super::row_ui(ui, "recognition", recognition);
            let next = frame
                .changes
                .first()
                .map_or("none within the horizon".to_owned(), |c| {
                    format!("{} -> {} in {:.2} s", c.from.name(), c.to.name(), c.ahead_s)
                });
            super::row_ui(ui, "next change", next);
        });
        ui.horizontal(|ui| {
            let l = ui.label("show");
            egui::ComboBox::from_id_salt("hmm_primitive")
                .selected_text(match state.hmm_primitive {
                    None => "recognised".to_owned(),
                    Some(i) => h.names.get(i).cloned().unwrap_or_default(),
                })
                .show_ui(ui, |ui| {
                    ui.selectable_value(&mut state.hmm_primitive, None, "recognised");
                    for (i, n) in h.names.iter().enumerate() {
                        ui.selectable_value(&mut state.hmm_primitive, Some(i), n);
                    }
                })
                .response
                .labelled_by(l.id);
            ui.checkbox(&mut state.show_hmm_overlay, "ghost + GMR in 3D");
        });
        ui.label(egui::RichText::new("Transitions").strong());
        heatmap_ui(ui, p, current);
        ui.label(egui::RichText::new("State durations").strong());
        if let Some(k) = states_ui(ui, p, current, state.hmm_state) {
            state.hmm_state = if state.hmm_state == Some(k) {
                None
            } else {
                Some(k)
            };
        }
        ui.label(egui::RichText::new("GMR reproduction (foot heights)").strong());
        let phase = frame.phase_s;
        if let Some([lm, rm, lu, ll, ru, rl]) = self.gmr_series(&h, primitive) {
            let faint = |c: [u8; 4]| theme::color32([c[0], c[1], c[2], 110]);
            Plot::new("gmr_plot")
                .height(110.0)
                .x_axis_label("phase (s); mean, +-1 sd")
                .allow_scroll(false)
                .allow_drag(false)
                .allow_zoom(false)
                .show(ui, |plot| {
                    for (name, pts, c) in [
                        ("left +1 sd", lu, theme::HUMAN_LEFT),
                        ("left -1 sd", ll, theme::HUMAN_LEFT),
                        ("right +1 sd", ru, theme::HUMAN_RIGHT),
                        ("right -1 sd", rl, theme::HUMAN_RIGHT),
                    ] {
                        plot.line(Line::new(name, pts.as_slice()).color(faint(c)).width(1.0));
                    }
                    plot.line(
                        Line::new("left foot", lm.as_slice())
                            .color(theme::color32(theme::HUMAN_LEFT))
                            .width(2.0),
                    );
                    plot.line(
                        Line::new("right foot", rm.as_slice())
                            .color(theme::color32(theme::HUMAN_RIGHT))
                            .width(2.0),
                    );
                    if recognised {
                        plot.vline(VLine::new("phase", phase).color(theme::PLAYHEAD));
                    }
                });
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn heat_is_monotone_in_brightness() {
        let lum = |c: egui::Color32| u32::from(c.r()) + u32::from(c.g()) + u32::from(c.b());
        let a = lum(heat(0.0));
        let b = lum(heat(0.01));
        let c = lum(heat(1.0));
        assert!(a < b && b < c, "{a} {b} {c}");
    }
}
