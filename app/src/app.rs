//! The eframe application: panel layout, the 3D viewport widget (scene rendered into
//! our own texture through the wgpu render state and shown as an egui image), input
//! (orbit/pan/zoom, space = play/pause, D = demo mode, E = emergency stop of the control
//! loop), playback ticking, the per-frame state update (analysis, loop telemetry) and the
//! in-app frame timer.

use std::time::Instant;

use crate::panels::hmm::HmmPanel;
use crate::panels::params::ParamsPanel;
use crate::panels::plots::PlotsPanel;
use crate::panels::robot::RobotPanel;
use crate::panels::source::SourcePanel;
use crate::panels::timeline::TimelinePanel;
use crate::panels::{collapsing_ui, Panel};
use crate::robot_view::LinkShape;
use crate::state::{ViewLayout, WorkbenchState};
use crate::theme;
use crate::viewport::build::{compose_frame, empty_frame, VIEW_GAP_PX};
use crate::viewport::renderer::SceneRenderer;
use crate::viewport::scene::FrameSpec;

/// MSAA sample count of the interactive 3D views: `MIMIC_MSAA` (1 or 4) if set, else
/// 1 on software rasterisers (where 4× MSAA doubles the frame time) and 4 on GPUs.
/// Headless snapshots always use 4 (quality over time).
pub fn msaa_samples(adapter: &wgpu::Adapter) -> u32 {
    match std::env::var("MIMIC_MSAA").ok().as_deref() {
        Some("1") => 1,
        Some("4") => 4,
        _ if adapter.get_info().device_type == wgpu::DeviceType::Cpu => 1,
        _ => 4,
    }
}

/// GPU side of the viewport, created on first use from the wgpu render state.
struct ViewportGpu {
    renderer: SceneRenderer,
    adapter_name: String,
    texture_id: Option<egui::TextureId>,
    frame: FrameSpec,
    shapes: Vec<(usize, LinkShape)>,
}

/// Exponential moving average of the CPU time of one UI frame.
#[derive(Copy, Clone, Debug, Default, PartialEq)]
pub struct FrameTimer {
    /// Smoothed CPU time per frame, milliseconds.
    pub mean_ms: f64,
    /// Last frame's CPU time, milliseconds.
    pub last_ms: f64,
    /// Part of the last frame spent building, encoding and submitting the 3D scene, ms.
    pub scene_last_ms: f64,
    /// Of which: building the scene description from the state, ms.
    pub compose_last_ms: f64,
    /// Of which: uploading and encoding the render pass, ms.
    pub encode_last_ms: f64,
    /// Of which: `queue.submit`, ms.
    pub submit_last_ms: f64,
    pub frames: u64,
}

impl FrameTimer {
    fn record(&mut self, ms: f64) {
        self.last_ms = ms;
        self.mean_ms = if self.frames == 0 {
            ms
        } else {
            0.9 * self.mean_ms + 0.1 * ms
        };
        self.frames += 1;
    }
}

/// The workbench application.
pub struct WorkbenchApp {
    pub state: WorkbenchState,
    pub frame_timer: FrameTimer,
    /// Whether the frame timer is drawn (off in snapshot tests: its numbers vary).
    pub show_frame_time: bool,
    timeline: TimelinePanel,
    plots: PlotsPanel,
    params: ParamsPanel,
    hmm: HmmPanel,
    robot: RobotPanel,
    source: SourcePanel,
    gpu: Option<ViewportGpu>,
    gpu_error: Option<String>,
    /// `--quit-after-s`: when the window closes by itself, and where its report goes.
    pub exit_after: Option<ExitAfter>,
}

/// A window that closes by itself after a while (`--quit-after-s`), writing what its control
/// loop did (`--report`).
#[derive(Debug, Clone)]
pub struct ExitAfter {
    /// When the window opened.
    pub opened: std::time::Instant,
    /// Seconds of wall-clock time it stays open.
    pub after_s: f64,
    /// The JSON report's file.
    pub report: Option<std::path::PathBuf>,
    /// Whether the close has been asked for.
    pub closing: bool,
}

/// What a window that closed by itself reports: the wall time it ran, its frames, and its
/// control loop's report and counts.
#[derive(Debug, serde::Serialize)]
pub struct ExitReport<'a> {
    pub wall_s: f64,
    pub frames: u64,
    /// Mean CPU time of the UI per frame (ms).
    pub ui_frame_ms_mean: f64,
    pub robot: Option<&'a str>,
    pub mode: Option<mimic_core::runtime::Mode>,
    pub loop_error: Option<&'a str>,
    pub loop_report: Option<&'a mimic_core::runtime::RunReport>,
    pub steps: Option<&'a crate::control::StepCounts>,
    /// The largest torso tilt the simulated robot showed in the ticks the UI drew (rad).
    pub max_torso_tilt_rad: f64,
}

impl WorkbenchApp {
    /// Creates the app on a state (eframe entry point).
    pub fn new(cc: &eframe::CreationContext<'_>, state: WorkbenchState) -> WorkbenchApp {
        theme::apply(&cc.egui_ctx);
        Self::from_state(state)
    }

    /// Creates the app without an eframe context (tests; call [`theme::apply`] yourself).
    pub fn from_state(state: WorkbenchState) -> WorkbenchApp {
        WorkbenchApp {
            state,
            frame_timer: FrameTimer::default(),
            show_frame_time: true,
            timeline: TimelinePanel,
            plots: PlotsPanel::default(),
            params: ParamsPanel,
            hmm: HmmPanel::default(),
            robot: RobotPanel::default(),
            source: SourcePanel,
            gpu: None,
            gpu_error: None,
            exit_after: None,
        }
    }

    /// With `--quit-after-s`: once its time is up, stops the control loop, writes the report
    /// and asks the window to close.
    pub fn check_exit(&mut self, ctx: &egui::Context) -> std::io::Result<()> {
        let Some(exit) = self.exit_after.as_mut() else {
            return Ok(());
        };
        let wall_s = exit.opened.elapsed().as_secs_f64();
        if exit.closing {
            return Ok(());
        }
        if wall_s < exit.after_s {
            // Wake up in time even when nothing else asks for a frame.
            ctx.request_repaint_after(std::time::Duration::from_millis(100));
            return Ok(());
        }
        exit.closing = true;
        let report_file = exit.report.clone();
        let robot = self.state.control.as_ref().map(|c| c.target.label());
        self.state.stop_loop();
        if let Some(path) = report_file {
            let v = &self.state.loop_view;
            let (loop_report, steps) = match &v.finished {
                Some((r, s)) => (r.as_ref(), s.as_ref()),
                None => (None, None),
            };
            let report = ExitReport {
                wall_s,
                frames: self.frame_timer.frames,
                ui_frame_ms_mean: self.frame_timer.mean_ms,
                robot: robot.as_deref(),
                mode: self.state.params.applied.mode,
                loop_error: v.error.as_deref(),
                loop_report,
                steps,
                max_torso_tilt_rad: self.state.loop_view.max_torso_tilt_rad,
            };
            let text = serde_json::to_string_pretty(&report).map_err(std::io::Error::other)?;
            std::fs::write(&path, text)?;
        }
        ctx.send_viewport_cmd(egui::ViewportCommand::Close);
        Ok(())
    }

    /// Name and backend of the adapter the 3D view renders on (after the first frame).
    pub fn gpu_adapter_name(&self) -> Option<&str> {
        self.gpu.as_ref().map(|g| g.adapter_name.as_str())
    }

    /// The whole UI for one frame. `render_state` is eframe's wgpu state (None: the 3D
    /// view says it needs the wgpu renderer).
    pub fn workbench_ui(
        &mut self,
        ui: &mut egui::Ui,
        render_state: Option<&egui_wgpu::RenderState>,
    ) {
        let started = Instant::now();
        self.handle_keys(ui.ctx());
        if self.state.playback.playing {
            let dt = f64::from(ui.input(|i| i.stable_dt)).min(0.1);
            self.state.tick(dt);
            ui.ctx().request_repaint();
        }
        self.state.update();
        if self.state.control.is_some() || self.state.analysis_pending() {
            // Telemetry and the analysis arrive on other threads.
            ui.ctx()
                .request_repaint_after(std::time::Duration::from_millis(30));
        }
        if self.state.demo_mode {
            egui::CentralPanel::no_frame().show(ui, |ui| {
                self.viewport_ui(ui, render_state);
            });
        } else {
            self.top_bar_ui(ui);
            egui::Panel::left("left_panel")
                .resizable(true)
                .default_size(theme::SIDE_PANEL_WIDTH)
                .show(ui, |ui| {
                    egui::ScrollArea::vertical().show(ui, |ui| {
                        collapsing_ui(ui, &mut self.source, &mut self.state, true);
                        collapsing_ui(ui, &mut self.params, &mut self.state, true);
                    });
                });
            egui::Panel::right("right_panel")
                .resizable(true)
                .default_size(theme::SIDE_PANEL_WIDTH)
                .show(ui, |ui| {
                    egui::ScrollArea::vertical().show(ui, |ui| {
                        collapsing_ui(ui, &mut self.robot, &mut self.state, true);
                        collapsing_ui(ui, &mut self.hmm, &mut self.state, true);
                    });
                });
            egui::Panel::bottom("bottom_panel")
                .resizable(true)
                .default_size(theme::BOTTOM_PANEL_HEIGHT)
                .show(ui, |ui| {
                    ui.add_space(theme::PANEL_MARGIN * 0.5);
                    self.timeline.panel_ui(ui, &mut self.state);
                    ui.separator();
                    self.plots.panel_ui(ui, &mut self.state);
                });
            egui::CentralPanel::no_frame().show(ui, |ui| {
                self.viewport_ui(ui, render_state);
            });
        }
        self.frame_timer
            .record(started.elapsed().as_secs_f64() * 1e3);
    }

    fn handle_keys(&mut self, ctx: &egui::Context) {
        let typing = ctx.egui_wants_keyboard_input();
        let (space, demo, escape, estop) = ctx.input(|i| {
            (
                i.key_pressed(egui::Key::Space),
                i.key_pressed(egui::Key::D) || i.key_pressed(egui::Key::F11),
                i.key_pressed(egui::Key::Escape),
                i.key_pressed(egui::Key::E),
            )
        });
        if estop && !typing {
            self.state
                .operator_request(mimic_core::runtime::OperatorRequest::EmergencyStop);
        }
        if typing {
            return;
        }
        if space {
            self.state.playback.playing = !self.state.playback.playing;
        }
        if demo {
            self.state.demo_mode = !self.state.demo_mode;
        }
        if escape {
            self.state.demo_mode = false;
        }
    }

    fn top_bar_ui(&mut self, ui: &mut egui::Ui) {
        egui::Panel::top("top_bar").show(ui, |ui| {
            ui.horizontal(|ui| {
                ui.label(egui::RichText::new("Mimic workbench").strong());
                ui.separator();
                ui.selectable_value(
                    &mut self.state.layout,
                    ViewLayout::SideBySide,
                    "Side by side",
                );
                ui.selectable_value(&mut self.state.layout, ViewLayout::Overlay, "Overlay");
                ui.separator();
                if ui.button("Demo mode (D)").clicked() {
                    self.state.demo_mode = true;
                }
                let mut follow = self.state.cameras[0].follow;
                if ui.checkbox(&mut follow, "follow").changed() {
                    for c in &mut self.state.cameras {
                        c.follow = follow;
                    }
                    self.state.refresh_pose();
                }
                if ui.button("Reset view").clicked() {
                    self.state.frame_cameras();
                }
                if self.show_frame_time {
                    ui.with_layout(egui::Layout::right_to_left(egui::Align::Center), |ui| {
                        ui.label(
                            egui::RichText::new(format!(
                                "{:.2} ms/frame CPU",
                                self.frame_timer.mean_ms
                            ))
                            .color(theme::TEXT_DIM),
                        );
                    });
                }
            });
        });
    }

    /// Which camera a point of the viewport belongs to.
    fn camera_at(&self, rect: egui::Rect, pos: egui::Pos2) -> usize {
        match self.state.layout {
            ViewLayout::SideBySide if pos.x > rect.center().x => 1,
            _ => 0,
        }
    }

    fn viewport_ui(&mut self, ui: &mut egui::Ui, render_state: Option<&egui_wgpu::RenderState>) {
        let rect = ui.available_rect_before_wrap();
        let response = ui.allocate_rect(rect, egui::Sense::click_and_drag());
        // Camera input.
        if let Some(pos) = response.interact_pointer_pos().or(response.hover_pos()) {
            let i = self.camera_at(rect, pos);
            let d = response.drag_delta();
            if let Some(cam) = self.state.cameras.get_mut(i) {
                if response.dragged_by(egui::PointerButton::Primary) {
                    cam.orbit(d.x, d.y);
                } else if response.dragged_by(egui::PointerButton::Secondary)
                    || response.dragged_by(egui::PointerButton::Middle)
                {
                    cam.pan(d.x, d.y, rect.height());
                }
                if response.hovered() {
                    let scroll = ui.input(|inp| inp.smooth_scroll_delta.y);
                    if scroll != 0.0 {
                        cam.zoom(scroll / 50.0);
                    }
                }
                if response.double_clicked() {
                    cam.follow = true;
                }
            }
            self.state.refresh_pose();
        }
        let ppp = ui.ctx().pixels_per_point();
        let size_px = [
            (rect.width() * ppp).round().max(1.0) as u32,
            (rect.height() * ppp).round().max(1.0) as u32,
        ];
        let painter = ui.painter_at(rect);
        match render_state {
            Some(rs) => {
                let t0 = Instant::now();
                if let Err(e) = self.render_scene(rs, size_px) {
                    self.gpu_error = Some(e);
                }
                self.frame_timer.scene_last_ms = t0.elapsed().as_secs_f64() * 1e3;
                if let Some(id) = self.gpu.as_ref().and_then(|g| g.texture_id) {
                    painter.image(
                        id,
                        rect,
                        egui::Rect::from_min_max(egui::pos2(0.0, 0.0), egui::pos2(1.0, 1.0)),
                        egui::Color32::WHITE,
                    );
                }
            }
            None => {
                painter.rect_filled(rect, 0.0, theme::color32(theme::BACKGROUND));
                painter.text(
                    rect.center(),
                    egui::Align2::CENTER_CENTER,
                    "the 3D view needs the wgpu renderer",
                    egui::FontId::proportional(16.0),
                    theme::TEXT_DIM,
                );
            }
        }
        self.view_labels_ui(&painter, rect, ppp);
    }

    fn render_scene(
        &mut self,
        rs: &egui_wgpu::RenderState,
        size_px: [u32; 2],
    ) -> Result<(), String> {
        let gpu = self.gpu.get_or_insert_with(|| ViewportGpu {
            renderer: SceneRenderer::new(&rs.device, Some(&rs.adapter), msaa_samples(&rs.adapter)),
            adapter_name: format!(
                "{} / {:?}",
                rs.adapter.get_info().name,
                rs.adapter.get_info().backend
            ),
            texture_id: None,
            frame: empty_frame(),
            shapes: Vec::new(),
        });
        let t0 = Instant::now();
        compose_frame(&self.state, size_px, &mut gpu.frame, &mut gpu.shapes);
        let t1 = Instant::now();
        let recreated = gpu.renderer.ensure_target(&rs.device, size_px);
        let cmd = gpu.renderer.render(&rs.device, &rs.queue, &gpu.frame);
        let t2 = Instant::now();
        rs.queue.submit(std::iter::once(cmd));
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| b.duration_since(a).as_secs_f64() * 1e3;
        self.frame_timer.compose_last_ms = ms(t0, t1);
        self.frame_timer.encode_last_ms = ms(t1, t2);
        self.frame_timer.submit_last_ms = ms(t2, t3);
        if recreated || gpu.texture_id.is_none() {
            let view = gpu
                .renderer
                .color_view()
                .ok_or_else(|| "scene renderer has no target".to_owned())?;
            let mut egui_renderer = rs.renderer.write();
            match gpu.texture_id {
                Some(id) => egui_renderer.update_egui_texture_from_wgpu_texture(
                    &rs.device,
                    view,
                    wgpu::FilterMode::Linear,
                    id,
                ),
                None => {
                    gpu.texture_id = Some(egui_renderer.register_native_texture(
                        &rs.device,
                        view,
                        wgpu::FilterMode::Linear,
                    ));
                }
            }
        }
        Ok(())
    }

    /// The demo overlay's "what the human does" and "predicted next step": from the running
    /// loop when it imitates a live stream or predicts (its stance estimator and online
    /// predictor), else from the offline analysis of the clip at the playhead.
    fn demo_status(&self) -> (&'static str, String) {
        use mimic_core::mocap::stance::Stance;
        let step = |changes: &[mimic_core::primitives::predictor::PredictedChange]| {
            changes
                .iter()
                .find(|c| c.from == Stance::DS && c.to != c.from)
                .map_or_else(
                    || "no step predicted".to_owned(),
                    |c| format!("next step: {} in {:.2} s", c.to.name(), c.ahead_s),
                )
        };
        let from_loop = self.state.loop_view.latest.filter(|t| {
            self.state.control.is_some()
                && (self.state.live.is_some() || t.mode == mimic_core::runtime::Mode::Predict)
        });
        if let Some(t) = from_loop {
            let next = if t.prediction_unrecognised {
                "motion not recognised: following with delay".to_owned()
            } else if t.primitive.valid {
                step(t.primitive.changes())
            } else if t.mode == mimic_core::runtime::Mode::Predict {
                "recognising...".to_owned()
            } else {
                "no step prediction (direct mode)".to_owned()
            };
            return (t.stance.name(), next);
        }
        let t = self.state.playback.t_s;
        let stance = self
            .state
            .loaded
            .as_ref()
            .and_then(|l| l.observed_at(t))
            .map_or("-", |(s, _)| s.name());
        let next = match self.state.analysis.hmm.as_ref().and_then(|h| h.at(t)) {
            Some(fp) => step(&fp.changes),
            None => "no step prediction (no model loaded)".to_owned(),
        };
        (stance, next)
    }

    fn view_labels_ui(&self, painter: &egui::Painter, rect: egui::Rect, ppp: f32) {
        let demo = self.state.demo_mode;
        let size = if demo { theme::DEMO_TEXT_SIZE } else { 14.0 };
        let font = egui::FontId::proportional(size);
        let margin = egui::vec2(theme::PANEL_MARGIN * 1.5, theme::PANEL_MARGIN);
        let robot_label = match self.state.robot.as_ref() {
            Some(r) => match (r.pose_source, self.state.loop_view.latest.as_ref()) {
                (crate::robot_view::PoseSource::LoopCommand, Some(t)) => format!(
                    "NAO - {} loop: {}",
                    self.state
                        .control
                        .as_ref()
                        .map_or_else(|| "control".to_owned(), |c| c.target.label()),
                    match t.safety.mode {
                        mimic_core::robot::safety::SafetyMode::Tracking => "imitating",
                        mimic_core::robot::safety::SafetyMode::Fallen => "fallen",
                        _ => "holding / standing",
                    }
                ),
                (crate::robot_view::PoseSource::Retargeted, _)
                    if self.state.viewing_loop_robot() =>
                {
                    "NAO - retargeted".to_owned()
                }
                (crate::robot_view::PoseSource::Retargeted, _) => {
                    format!("{} - retargeted", r.model_name)
                }
                _ if self.state.viewing_loop_robot() => "NAO".to_owned(),
                _ => r.model_name.clone(),
            },
            None => "NAO (model not loaded)".to_owned(),
        };
        let gap = VIEW_GAP_PX as f32 / ppp;
        match self.state.layout {
            ViewLayout::SideBySide => {
                painter.text(
                    rect.left_top() + margin,
                    egui::Align2::LEFT_TOP,
                    "Human",
                    font.clone(),
                    egui::Color32::WHITE,
                );
                painter.text(
                    egui::pos2(rect.center().x + gap + margin.x, rect.top() + margin.y),
                    egui::Align2::LEFT_TOP,
                    robot_label,
                    font.clone(),
                    egui::Color32::WHITE,
                );
            }
            ViewLayout::Overlay => {
                painter.text(
                    rect.left_top() + margin,
                    egui::Align2::LEFT_TOP,
                    "Human + NAO",
                    font.clone(),
                    egui::Color32::WHITE,
                );
            }
        }
        if let Some(e) = self.gpu_error.as_ref() {
            painter.text(
                rect.center(),
                egui::Align2::CENTER_CENTER,
                e,
                egui::FontId::proportional(14.0),
                egui::Color32::RED,
            );
        }
        if demo {
            let (stance, next) = self.demo_status();
            let bottom = rect.left_bottom() + egui::vec2(margin.x, -margin.y * 2.0);
            painter.text(
                bottom,
                egui::Align2::LEFT_BOTTOM,
                format!("human stance: {stance}   |   {next}"),
                font,
                egui::Color32::WHITE,
            );
            painter.text(
                rect.right_bottom() - margin,
                egui::Align2::RIGHT_BOTTOM,
                "D / Esc: leave demo mode",
                egui::FontId::proportional(13.0),
                theme::TEXT_DIM,
            );
        }
    }
}

impl eframe::App for WorkbenchApp {
    fn ui(&mut self, ui: &mut egui::Ui, frame: &mut eframe::Frame) {
        let rs = frame.wgpu_render_state().cloned();
        self.workbench_ui(ui, rs.as_ref());
        if let Err(e) = self.check_exit(ui.ctx()) {
            // The window closes anyway; the report's absence is what the caller sees.
            eprintln!("mimic-workbench: cannot write the --report file: {e}");
        }
    }
}
