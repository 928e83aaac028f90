//! Timeline: play/pause/speed/loop, the playhead, and stance bands — observed (from the
//! motion), predicted (the primitive predictor's expectation issued
//! [`crate::analysis::PREDICTION_LEAD_S`] earlier, with its predicted stance-change
//! markers) and ground truth (from the source's contact flags, when present). Clicking or
//! dragging in the bands scrubs.

use mimic_core::mocap::stance::{Stance, StanceChange};

use super::Panel;
use crate::state::WorkbenchState;
use crate::theme;

/// Timeline panel.
#[derive(Default)]
pub struct TimelinePanel;

/// Accessibility label of the scrub area (tests find it by this).
pub const SCRUB_LABEL: &str = "timeline";

fn band_ui(
    painter: &egui::Painter,
    rect: egui::Rect,
    times_s: &[f64],
    stances: &[Stance],
    duration_s: f64,
) {
    if duration_s <= 0.0 {
        return;
    }
    let x_of = |t: f64| rect.left() + (t / duration_s) as f32 * rect.width();
    let mut start = 0usize;
    for i in 1..=stances.len() {
        let end_of_run = i == stances.len() || stances.get(i) != stances.get(start);
        if !end_of_run {
            continue;
        }
        let (Some(s), Some(t0)) = (stances.get(start), times_s.get(start)) else {
            break;
        };
        let t1 = times_s.get(i).copied().unwrap_or(duration_s);
        let r = egui::Rect::from_x_y_ranges(x_of(*t0)..=x_of(t1), rect.y_range());
        painter.rect_filled(r, 0.0, theme::stance_color(*s));
        if r.width() > 18.0 {
            painter.text(
                r.center(),
                egui::Align2::CENTER_CENTER,
                s.name(),
                egui::FontId::proportional(10.0),
                egui::Color32::BLACK,
            );
        }
        start = i;
    }
}

fn change_markers(
    painter: &egui::Painter,
    rect: egui::Rect,
    changes: &[StanceChange],
    duration_s: f64,
) {
    for c in changes {
        let x = rect.left() + (c.t_s / duration_s) as f32 * rect.width();
        painter.line_segment(
            [egui::pos2(x, rect.top()), egui::pos2(x, rect.bottom())],
            egui::Stroke::new(1.0, egui::Color32::WHITE),
        );
    }
}

impl Panel for TimelinePanel {
    fn title(&self) -> &'static str {
        "Timeline"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let duration = state.duration_s();
        ui.horizontal(|ui| {
            let label = if state.playback.playing {
                "Pause"
            } else {
                "Play"
            };
            if ui.button(label).clicked() {
                state.playback.playing = !state.playback.playing;
            }
            let speed = ui.label("speed");
            ui.add(
                egui::DragValue::new(&mut state.playback.speed)
                    .range(0.05..=4.0)
                    .speed(0.01)
                    .suffix("x"),
            )
            .labelled_by(speed.id);
            ui.checkbox(&mut state.playback.looping, "loop");
            let mut t = state.playback.t_s;
            let slider = ui.add(
                egui::Slider::new(&mut t, 0.0..=duration.max(1e-3))
                    .text("time")
                    .suffix(" s")
                    .max_decimals(2),
            );
            if slider.changed() {
                state.seek(t);
            }
            ui.label(format!("/ {duration:.2} s"));
        });

        let rows: [(&str, bool); 3] = [
            ("observed", true),
            ("predicted", state.predicted.is_some()),
            (
                "ground truth",
                state
                    .loaded
                    .as_ref()
                    .is_some_and(|l| l.ground_truth.is_some()),
            ),
        ];
        let label_w = 84.0;
        let height = rows.len() as f32 * (theme::BAND_HEIGHT + 3.0);
        let (rect, response) = ui.allocate_exact_size(
            egui::vec2(ui.available_width(), height),
            egui::Sense::click_and_drag(),
        );
        response.widget_info(|| egui::WidgetInfo::labeled(egui::Role::Slider, true, SCRUB_LABEL));
        let bands =
            egui::Rect::from_min_max(egui::pos2(rect.left() + label_w, rect.top()), rect.max);
        if let Some(p) = response.interact_pointer_pos() {
            if (response.clicked() || response.dragged()) && duration > 0.0 {
                let a = ((p.x - bands.left()) / bands.width()).clamp(0.0, 1.0);
                state.seek(f64::from(a) * duration);
            }
        }
        let painter = ui.painter_at(rect);
        for (i, (name, present)) in rows.iter().enumerate() {
            let y0 = rect.top() + i as f32 * (theme::BAND_HEIGHT + 3.0);
            let row = egui::Rect::from_min_size(
                egui::pos2(bands.left(), y0),
                egui::vec2(bands.width(), theme::BAND_HEIGHT),
            );
            painter.text(
                egui::pos2(rect.left(), row.center().y),
                egui::Align2::LEFT_CENTER,
                *name,
                egui::FontId::proportional(12.0),
                theme::TEXT_DIM,
            );
            painter.rect_filled(row, 2.0, ui.visuals().extreme_bg_color);
            let Some(l) = state.loaded.as_ref() else {
                continue;
            };
            match (i, present) {
                (0, _) => band_ui(&painter, row, &l.observed.t_s, &l.observed.stance, duration),
                (1, true) => {
                    if let Some(p) = state.predicted.as_ref() {
                        band_ui(&painter, row, &p.t_s, &p.stance, duration);
                        change_markers(&painter, row, &p.changes, duration);
                    }
                }
                (2, true) => {
                    if let Some(gt) = l.ground_truth.as_ref() {
                        band_ui(&painter, row, &l.observed.t_s, gt, duration);
                    }
                }
                _ => {
                    painter.text(
                        row.center(),
                        egui::Align2::CENTER_CENTER,
                        if i == 1 && state.analysis_pending() {
                            "predicting..."
                        } else if i == 1 {
                            "no model loaded"
                        } else {
                            "not in source"
                        },
                        egui::FontId::proportional(11.0),
                        theme::TEXT_DIM,
                    );
                }
            }
        }
        if duration > 0.0 {
            let x = bands.left() + (state.playback.t_s / duration) as f32 * bands.width();
            painter.line_segment(
                [egui::pos2(x, rect.top()), egui::pos2(x, rect.bottom())],
                egui::Stroke::new(2.0, theme::PLAYHEAD),
            );
        }
    }
}
