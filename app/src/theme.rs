//! Colour and spacing tokens of the workbench, the one place they live. Colours are
//! sRGB bytes (egui `Color32` order, alpha not premultiplied); the 3D renderer converts
//! them to linear with [`crate::viewport::gpu::linear_from_srgba`].

use egui::Color32;

/// sRGB colour with straight alpha.
pub type Srgba = [u8; 4];

pub const BACKGROUND: Srgba = [22, 24, 29, 255];
pub const GROUND: Srgba = [40, 44, 52, 255];
pub const GRID_STRENGTH: f32 = 0.55;
/// Minor grid cell, metres (major lines every 4 cells = 1 m).
pub const GRID_CELL_M: f32 = 0.25;

pub const HUMAN_LEFT: Srgba = [86, 156, 255, 255];
pub const HUMAN_RIGHT: Srgba = [255, 142, 64, 255];
pub const HUMAN_CENTRE: Srgba = [222, 224, 230, 255];
pub const HUMAN_JOINT: Srgba = [250, 250, 250, 255];
pub const SELECTED: Srgba = [255, 235, 80, 255];

pub const ROBOT_BODY: Srgba = [232, 234, 238, 255];
/// The robot's accent (chest plate, eye band): NAO's blue.
pub const ROBOT_ACCENT: Srgba = [52, 118, 204, 255];
pub const ROBOT_JOINT: Srgba = [120, 124, 134, 255];

pub const SUPPORT_FILL: Srgba = [90, 210, 130, 60];
pub const SUPPORT_EDGE: Srgba = [100, 230, 140, 230];
pub const CONTACT_LEFT: Srgba = [86, 156, 255, 130];
pub const CONTACT_RIGHT: Srgba = [255, 142, 64, 130];
pub const ZMP_DESIRED: Srgba = [255, 214, 64, 255];
pub const ZMP_MEASURED: Srgba = [255, 84, 84, 255];
pub const COM: Srgba = [196, 120, 255, 255];
pub const SWING_TARGET: Srgba = [255, 255, 255, 160];

pub const STANCE_DS: Color32 = Color32::from_rgb(110, 190, 120);
pub const STANCE_LS: Color32 = Color32::from_rgb(86, 156, 255);
pub const STANCE_RS: Color32 = Color32::from_rgb(255, 142, 64);
pub const PLAYHEAD: Color32 = Color32::from_rgb(255, 235, 80);
pub const TEXT_DIM: Color32 = Color32::from_rgb(150, 154, 162);
pub const ERROR: Color32 = Color32::from_rgb(255, 110, 110);
pub const OK: Color32 = Color32::from_rgb(120, 220, 140);
pub const ESTOP: Color32 = Color32::from_rgb(190, 30, 30);
pub const LIKELIHOOD: Color32 = Color32::from_rgb(90, 110, 150);
pub const LIKELIHOOD_TOP: Color32 = Color32::from_rgb(120, 200, 255);

/// HMM state mean pose ghost (3D view).
pub const GHOST: Srgba = [170, 255, 230, 110];
/// GMR-predicted foot paths (3D view).
pub const GMR_PATH: Srgba = [120, 255, 200, 200];
/// The robot's measured support polygon (simulator).
pub const ROBOT_SUPPORT_FILL: Srgba = [90, 210, 130, 50];

/// Spacing, egui points.
pub const PANEL_MARGIN: f32 = 8.0;
pub const ITEM_SPACING: f32 = 6.0;
pub const SIDE_PANEL_WIDTH: f32 = 270.0;
pub const BOTTOM_PANEL_HEIGHT: f32 = 270.0;
pub const BAND_HEIGHT: f32 = 16.0;
pub const DEMO_TEXT_SIZE: f32 = 28.0;

/// Colour of a stance band.
pub fn stance_color(s: mimic_core::mocap::stance::Stance) -> Color32 {
    use mimic_core::mocap::stance::Stance;
    match s {
        Stance::DS => STANCE_DS,
        Stance::LS => STANCE_LS,
        Stance::RS => STANCE_RS,
    }
}

/// egui colour of a theme colour.
pub fn color32(c: Srgba) -> Color32 {
    Color32::from_rgba_unmultiplied(c[0], c[1], c[2], c[3])
}

/// Applies the workbench look to an egui context (dark visuals, spacing).
pub fn apply(ctx: &egui::Context) {
    ctx.set_theme(egui::Theme::Dark);
    ctx.all_styles_mut(|style| {
        style.spacing.item_spacing = egui::vec2(ITEM_SPACING, ITEM_SPACING * 0.75);
    });
}
