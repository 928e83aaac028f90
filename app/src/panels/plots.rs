//! Plots over time (egui_plot): the human's foot heights against the stance height
//! threshold (for tuning), and the robot's ZMP/CoM x and y (measured ZMP low-passed at the
//! snapshot's cut-off, CoM; desired when a balance stage provides it) with the bounds of
//! the robot's support polygon, when the control loop provides them. Foot series are
//! cached per loaded clip, not rebuilt per frame.

use egui_plot::{Corner, HLine, Legend, Line, Plot, PlotPoint, VLine};
use mimic_core::mocap::skeleton::Side;

use super::Panel;
use crate::state::{Trace, WorkbenchState};
use crate::theme;

/// Which plot is shown.
#[derive(Copy, Clone, Debug, PartialEq, Eq, Default)]
pub enum PlotTab {
    #[default]
    Feet,
    Balance,
}

/// Plots panel.
#[derive(Default)]
pub struct PlotsPanel {
    pub tab: PlotTab,
    cache_key: Option<(std::path::PathBuf, usize)>,
    foot_height: [Vec<PlotPoint>; 2],
}

impl PlotsPanel {
    fn refresh_cache(&mut self, state: &WorkbenchState) {
        let Some(l) = state.loaded.as_ref() else {
            self.cache_key = None;
            self.foot_height = [Vec::new(), Vec::new()];
            return;
        };
        let key = (l.path.clone(), l.clip.frames.len());
        if self.cache_key.as_ref() == Some(&key) {
            return;
        }
        for side in Side::BOTH {
            let series = &mut self.foot_height[side.index()];
            series.clear();
            series.extend(l.clip.frames.iter().filter_map(|f| {
                f.foot(side)
                    .map(|p| PlotPoint::new(f.t_s, p.min_height_m()))
            }));
        }
        self.cache_key = Some(key);
    }

    fn trace_line<'a>(name: &str, trace: &Trace, axis: usize, color: [u8; 4]) -> Line<'a> {
        let pts: Vec<[f64; 2]> = trace
            .points
            .iter()
            .filter_map(|p| Some([p[0], *p.get(axis + 1)?]))
            .collect();
        Line::new(name.to_owned(), pts).color(theme::color32(color))
    }
}

impl Panel for PlotsPanel {
    fn title(&self) -> &'static str {
        "Plots"
    }

    fn panel_ui(&mut self, ui: &mut egui::Ui, state: &mut WorkbenchState) {
        self.refresh_cache(state);
        ui.horizontal(|ui| {
            ui.selectable_value(&mut self.tab, PlotTab::Feet, "Foot height");
            ui.selectable_value(&mut self.tab, PlotTab::Balance, "ZMP / CoM");
        });
        let t = state.playback.t_s;
        let height = ui.available_height().max(60.0);
        match self.tab {
            PlotTab::Feet => {
                if state.loaded.is_none() {
                    ui.label("no clip loaded");
                    return;
                }
                let threshold = state.params.edit.stance.max_support_height_m;
                Plot::new("foot_height_plot")
                    .height(height)
                    .legend(Legend::default().position(Corner::LeftTop))
                    .x_axis_label("t (s)")
                    .y_axis_label("m")
                    .allow_scroll(false)
                    .show(ui, |plot| {
                        plot.line(
                            Line::new("left foot", self.foot_height[0].as_slice())
                                .color(theme::color32(theme::HUMAN_LEFT)),
                        );
                        plot.line(
                            Line::new("right foot", self.foot_height[1].as_slice())
                                .color(theme::color32(theme::HUMAN_RIGHT)),
                        );
                        plot.hline(
                            HLine::new("max support height", threshold).color(theme::TEXT_DIM),
                        );
                        plot.vline(VLine::new("playhead", t).color(theme::PLAYHEAD));
                    });
            }
            PlotTab::Balance => {
                let tr = &state.traces;
                if tr.zmp_desired.points.is_empty()
                    && tr.zmp_measured.points.is_empty()
                    && tr.com.points.is_empty()
                {
                    ui.label(
                        "no balance data: start the control loop (robot panel) on the simulator",
                    );
                    return;
                }
                let now = tr
                    .com
                    .points
                    .back()
                    .or(tr.zmp_measured.points.back())
                    .map_or(t, |p| p[0]);
                let half = (height * 0.5 - 4.0).max(40.0);
                for (axis, name) in [(0usize, "x (m)"), (1, "y (m)")] {
                    let bounds = tr
                        .robot_support
                        .iter()
                        .filter_map(|p| p.get(axis).copied())
                        .fold(None, |acc: Option<(f32, f32)>, v| match acc {
                            None => Some((v, v)),
                            Some((lo, hi)) => Some((lo.min(v), hi.max(v))),
                        });
                    Plot::new(("balance_plot", axis))
                        .height(half)
                        .legend(Legend::default().position(Corner::LeftTop))
                        .y_axis_label(name)
                        .allow_scroll(false)
                        .show(ui, |plot| {
                            plot.line(Self::trace_line(
                                "ZMP desired",
                                &tr.zmp_desired,
                                axis,
                                theme::ZMP_DESIRED,
                            ));
                            plot.line(Self::trace_line(
                                "ZMP measured",
                                &tr.zmp_measured,
                                axis,
                                theme::ZMP_MEASURED,
                            ));
                            plot.line(Self::trace_line("CoM", &tr.com, axis, theme::COM));
                            if let Some((lo, hi)) = bounds {
                                for v in [lo, hi] {
                                    plot.hline(
                                        HLine::new("support polygon", f64::from(v))
                                            .color(theme::color32(theme::SUPPORT_EDGE)),
                                    );
                                }
                            }
                            plot.vline(VLine::new("now", now).color(theme::PLAYHEAD));
                        });
                }
            }
        }
    }
}
