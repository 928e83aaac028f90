//! The workbench panels, one file each, behind the small [`Panel`] trait. Panels read
//! and edit [`WorkbenchState`]; they hold only UI-local state (e.g. which plot tab is
//! open). Functions taking a `Ui` end in `_ui`.

pub mod hmm;
pub mod params;
pub mod plots;
pub mod robot;
pub mod source;
pub mod timeline;

use crate::state::WorkbenchState;

/// A panel of the workbench.
pub trait Panel {
    /// Title shown above the panel.
    fn title(&self) -> &'static str;
    /// Draws the panel and applies the user's edits to `state`.
    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState);
}

/// Draws a panel under a collapsing header named by its title.
pub fn collapsing_ui(
    ui: &mut egui::Ui,
    panel: &mut dyn Panel,
    state: &mut WorkbenchState,
    open: bool,
) {
    egui::CollapsingHeader::new(egui::RichText::new(panel.title()).strong())
        .default_open(open)
        .show(ui, |ui| panel.panel_ui(ui, state));
}

/// The recognised primitive's recognition as the panels write it: its margin, or why there
/// is none.
pub(crate) fn recognition_text(r: mimic_core::primitives::Recognition) -> String {
    use mimic_core::primitives::Recognition;
    match r {
        Recognition::Margin(m) => format!("margin {m:+.1} nats/frame"),
        Recognition::Filling => "window filling".to_owned(),
        Recognition::Uncalibrated => "no calibration in the model".to_owned(),
    }
}

/// A grid row: dim label and value.
pub(crate) fn row_ui(ui: &mut egui::Ui, label: &str, value: impl Into<egui::WidgetText>) {
    ui.label(egui::RichText::new(label).color(crate::theme::TEXT_DIM));
    ui.label(value);
    ui.end_row();
}
