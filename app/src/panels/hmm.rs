//! HMM inspector: primitive likelihoods, Viterbi state, transition matrix, durations.
//! Shows what a loaded motion-primitive model provides; without one it says so.

use super::Panel;
use crate::state::WorkbenchState;

/// HMM inspector panel.
#[derive(Default)]
pub struct HmmPanel;

impl Panel for HmmPanel {
    fn title(&self) -> &'static str {
        "HMM inspector"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        match state.predicted.as_ref() {
            None => {
                ui.label("no model loaded");
                ui.label(
                    egui::RichText::new(
                        "Train or load a primitive database to see likelihoods, the Viterbi \
                         state and the transition matrix.",
                    )
                    .color(crate::theme::TEXT_DIM)
                    .small(),
                );
            }
            Some(track) => {
                ui.label(format!(
                    "predicted stance: {} frames, {} changes",
                    track.stance.len(),
                    track.changes.len()
                ));
            }
        }
    }
}
