//! Source panel: what is loaded (file or session), its format facts, load errors; the
//! live MVN stream (listen address, start/stop, packet statistics: datagrams, complete
//! samples and their rate, lost, incomplete, duplicated, reordered, late, truncated and
//! malformed datagrams, age of the latest sample, the performer; the sender the stream is
//! pinned to and the datagrams dropped from other senders); rerun export.

use super::{row_ui, Panel};
use crate::state::{Source, WorkbenchState};
use crate::theme;
use mimic_core::net::PeerPolicy;

/// Source panel.
#[derive(Default)]
pub struct SourcePanel;

/// Labels tests find.
pub const LISTEN_LABEL: &str = "Listen";
pub const STOP_LISTEN_LABEL: &str = "Stop listening";
pub const LIVE_ADDRESS_LABEL: &str = "stream address";
pub const SENDER_LABEL: &str = "sender";
pub const DROPPED_LABEL: &str = "dropped, other senders";

impl SourcePanel {
    fn live_ui(ui: &mut egui::Ui, state: &mut WorkbenchState) {
        ui.label(egui::RichText::new("Live MVN stream").strong());
        let now = std::time::Instant::now();
        match state.live.as_ref() {
            None => {
                ui.horizontal(|ui| {
                    let l = ui.label(LIVE_ADDRESS_LABEL);
                    ui.add(
                        egui::TextEdit::singleline(&mut state.live_url)
                            .hint_text(crate::live::DEFAULT_URL)
                            .desired_width(150.0),
                    )
                    .labelled_by(l.id);
                    if ui
                        .button(LISTEN_LABEL)
                        .on_hover_text(
                            "receive Xsens MVN network streaming (UDP); the stream becomes \
                             the human pose and the control loop's input. Only one sender is \
                             admitted: the one named by ?from=ADDR, else the first heard",
                        )
                        .clicked()
                    {
                        let url = state.live_url.clone();
                        let _ = state.start_live(&url);
                    }
                });
            }
            Some(l) => {
                let st = &l.stats;
                egui::Grid::new("live_grid").num_columns(2).show(ui, |ui| {
                    row_ui(ui, "listening on", l.addr.to_string());
                    let sender = match (st.sender.peer, l.policy) {
                        (Some(p), PeerPolicy::Only(_)) => format!("{p} (configured)"),
                        (Some(p), PeerPolicy::FirstHeard) => format!("{p} (first heard)"),
                        (None, PeerPolicy::Only(want)) => format!("waiting for {want}"),
                        (None, PeerPolicy::FirstHeard) => "none yet".to_owned(),
                    };
                    row_ui(ui, SENDER_LABEL, sender);
                    let dropped = match st.sender.last_foreign {
                        Some(a) if st.sender.dropped_foreign > 0 => egui::RichText::new(format!(
                            "{} (latest from {a})",
                            st.sender.dropped_foreign
                        ))
                        .color(theme::ERROR),
                        _ => egui::RichText::new("0"),
                    };
                    row_ui(ui, DROPPED_LABEL, dropped);
                    if let Some(c) = l.character.as_ref() {
                        row_ui(ui, "performer", c.as_str());
                    }
                    row_ui(
                        ui,
                        "samples",
                        format!("{} complete, {:.0} Hz", st.samples_complete, l.rate_hz()),
                    );
                    row_ui(ui, "datagrams", format!("{} received", st.received));
                    row_ui(
                        ui,
                        "lost / incomplete",
                        format!("{} / {}", st.lost, st.incomplete),
                    );
                    row_ui(
                        ui,
                        "dup / reordered / late",
                        format!("{} / {} / {}", st.duplicates, st.reordered, st.late),
                    );
                    row_ui(
                        ui,
                        "truncated / malformed",
                        format!("{} / {}", st.truncated, st.malformed),
                    );
                    let age = match l.age_s(now) {
                        Some(a) if a < 0.5 => {
                            egui::RichText::new(format!("{:.0} ms", a * 1e3)).color(theme::OK)
                        }
                        Some(a) => {
                            egui::RichText::new(format!("{a:.1} s (stalled)")).color(theme::ERROR)
                        }
                        None => egui::RichText::new("no sample yet").color(theme::TEXT_DIM),
                    };
                    row_ui(ui, "latest sample", age);
                    if let Some(s) = l.sample() {
                        row_ui(
                            ui,
                            "sample / time code",
                            format!("#{} / {} ms", s.sample_counter, s.time_code_ms),
                        );
                    }
                });
                if ui.button(STOP_LISTEN_LABEL).clicked() {
                    state.stop_live();
                }
                if state.control.is_none() {
                    // New samples arrive on the receiver thread (the running loop already
                    // keeps the UI repainting).
                    ui.ctx()
                        .request_repaint_after(std::time::Duration::from_millis(50));
                }
            }
        }
        if let Some(e) = state.live_error.as_ref() {
            ui.colored_label(theme::ERROR, e);
        }
    }
}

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
            });
        if let Some(e) = state.load_error.as_ref() {
            ui.colored_label(theme::ERROR, e);
        }
        ui.separator();
        Self::live_ui(ui, state);
        ui.separator();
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
