//! Source panel: what is loaded (file or session), its format facts, load errors.

use super::{row_ui, Panel};
use crate::state::{Source, WorkbenchState};

/// Source panel.
#[derive(Default)]
pub struct SourcePanel;

impl Panel for SourcePanel {
    fn title(&self) -> &'static str {
        "Source"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        let (kind, path) = match &state.source {
            Source::Session(p) => ("session", p),
            Source::Clip(p) => ("file", p),
        };
        let name = path.file_name().map_or_else(
            || path.display().to_string(),
            |n| n.to_string_lossy().into_owned(),
        );
        egui::Grid::new("source_grid")
            .num_columns(2)
            .show(ui, |ui| {
                row_ui(ui, kind, name);
                if let Some(l) = state.loaded.as_ref() {
                    let m = &l.clip.meta;
                    row_ui(ui, "format", format!("{} ({})", m.format, m.skeleton));
                    row_ui(
                        ui,
                        "frames",
                        format!("{} @ {:.0} Hz", l.clip.frames.len(), l.clip.rate_hz),
                    );
                    row_ui(ui, "duration", format!("{:.2} s", l.clip.duration_s()));
                    row_ui(ui, "unit", m.unit.symbol());
                    row_ui(ui, "ground offset", format!("{:+.3} m", m.ground_offset_m));
                    row_ui(
                        ui,
                        "calibration frames",
                        format!("{} dropped", m.dropped_calibration_frames),
                    );
                    row_ui(ui, "steps (observed)", l.observed.step_count().to_string());
                }
                row_ui(ui, "live stream", "not connected");
            });
        if let Some(e) = state.load_error.as_ref() {
            ui.colored_label(egui::Color32::from_rgb(255, 110, 110), e);
        }
        ui.horizontal(|ui| {
            if ui.button("Reload").clicked() {
                state.reload();
            }
            let busy = state.rerun_export.busy();
            let out = crate::export::default_rrd_path(&state.source);
            if ui
                .add_enabled(!busy, egui::Button::new("Export .rrd"))
                .on_hover_text(format!("write {}", out.display()))
                .clicked()
            {
                state.rerun_export.start(&state.source, out.clone(), false);
            }
            if ui
                .add_enabled(!busy, egui::Button::new("Open in rerun"))
                .on_hover_text("export, then start the rerun viewer on the file")
                .clicked()
            {
                state.rerun_export.start(&state.source, out, true);
            }
        });
        if state.rerun_export.busy() {
            state.rerun_export.poll();
            ui.horizontal(|ui| {
                ui.spinner();
                ui.label("exporting to rerun…");
            });
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(100));
        }
        match state.rerun_export.status.as_ref() {
            Some(Ok(p)) => {
                ui.label(format!("wrote {}", p.display()));
            }
            Some(Err(e)) => {
                ui.colored_label(egui::Color32::from_rgb(255, 110, 110), e);
            }
            None => {}
        }
    }
}
