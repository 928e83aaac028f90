//! Command line of `mimic-workbench`:
//!
//! ```text
//! mimic-workbench [--session DIR | --clip FILE] [--robot sim|lola|lola:PATH|mock|none] [--robot-model URDF]
//!                 [--snapshot OUT.png [--time T] [--size WxH] [--view side-by-side|overlay|demo|ui]
//!                  [--simulate]]
//! ```
//! Without `--snapshot` a window opens (needs a display: X11 or Wayland; under CI run
//! it inside `Xvfb`) and the control loop starts on `--robot` (default: the simulated
//! NAO). With it, one frame is rendered offscreen through the same renderer, after the
//! offline analysis of the clip (retargeted pose, predicted stance); `--simulate` first
//! runs the simulated control loop over the clip up to `--time` (deterministic), so the
//! robot shows the loop's command and the ZMP/CoM traces are the simulator's.

use std::path::PathBuf;

use clap::{Parser, ValueEnum};

use crate::state::{Source, ViewLayout, WorkbenchState};

/// Views `--snapshot` can render.
#[derive(Copy, Clone, Debug, PartialEq, Eq, ValueEnum)]
pub enum SnapshotView {
    /// Human | robot.
    SideBySide,
    /// Human and robot in one view.
    Overlay,
    /// Demo mode: the large side-by-side views with the visitor overlay (whole window).
    Demo,
    /// The whole workbench window: panels, timeline, plots and the 3D views.
    Ui,
}

/// Arguments.
#[derive(Debug, Parser)]
#[command(
    name = "mimic-workbench",
    about = "Mimic workbench: watch, tune and inspect imitation"
)]
pub struct Args {
    /// Session folder (reads `clip = "..."` from its session.toml).
    #[arg(long, conflicts_with = "clip")]
    pub session: Option<PathBuf>,
    /// A motion file (BVH …).
    #[arg(long)]
    pub clip: Option<PathBuf>,
    /// Render one frame to this PNG without a window, then exit.
    #[arg(long)]
    pub snapshot: Option<PathBuf>,
    /// Session time of the snapshot, seconds.
    #[arg(long, default_value_t = 0.0)]
    pub time: f64,
    /// Snapshot size in pixels, WxH.
    #[arg(long, default_value = "1280x720", value_parser = parse_size)]
    pub size: [u32; 2],
    /// What the snapshot shows.
    #[arg(long, value_enum, default_value_t = SnapshotView::SideBySide)]
    pub view: SnapshotView,
    /// Robot backend of the control loop the window starts: sim, lola, lola:PATH, mock,
    /// remote:IP:PORT (watch and steer a `mimic run --remote` on the robot) or none.
    #[arg(long, default_value = "sim", value_parser = parse_robot)]
    pub robot: RobotChoice,
    /// Robot model the 3D view shows and the clip is retargeted onto: any humanoid URDF
    /// (automatic mapping; default: NAO V50, the control loop's robot).
    #[arg(long)]
    pub robot_model: Option<PathBuf>,
    /// Snapshot: run the simulated control loop over the clip up to --time first.
    #[arg(long)]
    pub simulate: bool,
    /// Window: close by itself after this many seconds of wall-clock time (an unattended
    /// demo, or a long run that is measured).
    #[arg(long)]
    pub quit_after_s: Option<f64>,
    /// With --quit-after-s: write what the control loop did as JSON to this file (wall time,
    /// frames, the loop's ticks and deadline misses, falls, human lifts and the robot steps
    /// that followed them).
    #[arg(long, requires = "quit_after_s")]
    pub report: Option<PathBuf>,
}

/// What `--robot` asks for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum RobotChoice {
    /// No control loop (the human only).
    None,
    /// The control loop on this backend, or the remote robot's.
    Loop(crate::control::LoopTarget),
}

/// Parses `--robot`: a backend name, `remote:IP:PORT`, or `none`.
pub fn parse_robot(s: &str) -> Result<RobotChoice, String> {
    match s {
        "none" => Ok(RobotChoice::None),
        name => name.parse().map(RobotChoice::Loop),
    }
}

/// Parses `WxH`.
pub fn parse_size(s: &str) -> Result<[u32; 2], String> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .ok_or_else(|| format!("size `{s}` is not WxH"))?;
    let w: u32 = w.trim().parse().map_err(|e| format!("width `{w}`: {e}"))?;
    let h: u32 = h.trim().parse().map_err(|e| format!("height `{h}`: {e}"))?;
    if !(16..=8192).contains(&w) || !(16..=8192).contains(&h) {
        return Err(format!("size {w}x{h} out of range 16..8192"));
    }
    Ok([w, h])
}

impl Args {
    /// The source the arguments name (default: the demo session or bundled clip).
    pub fn source(&self) -> Source {
        match (&self.session, &self.clip) {
            (Some(s), _) => Source::Session(s.clone()),
            (None, Some(c)) => Source::Clip(c.clone()),
            (None, None) => Source::default_source(),
        }
    }
}

/// Runs the snapshot: loads, seeks, renders, writes the PNG.
pub fn run_snapshot(args: &Args, out: &std::path::Path) -> anyhow::Result<()> {
    let mut state = WorkbenchState::open(args.source());
    if let Some(urdf) = &args.robot_model {
        state.set_viewed_robot(Some(urdf));
        if let Some(e) = &state.viewed_robot_error {
            anyhow::bail!("--robot-model {}: {e}", urdf.display());
        }
    }
    if let Some(e) = state.load_error.as_ref() {
        anyhow::bail!("{e}");
    }
    state.layout = match args.view {
        SnapshotView::Overlay => ViewLayout::Overlay,
        SnapshotView::SideBySide | SnapshotView::Demo | SnapshotView::Ui => ViewLayout::SideBySide,
    };
    state.demo_mode = args.view == SnapshotView::Demo;
    state.wait_for_analysis();
    state.seek(args.time);
    if args.simulate {
        let clip = state
            .loaded
            .as_ref()
            .map(|l| std::sync::Arc::clone(&l.clip))
            .ok_or_else(|| anyhow::anyhow!("nothing loaded to simulate"))?;
        let run = crate::control::simulate_to(
            &clip,
            state.params.applied,
            args.time,
            state.database.as_deref(),
        )?;
        state.show_simulated_run(&run);
    }
    let mut headless = crate::snapshot::HeadlessRenderer::new()?;
    let image = match args.view {
        SnapshotView::SideBySide | SnapshotView::Overlay => {
            headless.render_state(&state, args.size)?
        }
        SnapshotView::Demo | SnapshotView::Ui => {
            let mut app = crate::WorkbenchApp::from_state(state);
            app.show_frame_time = false;
            let image = headless.render_app(&mut app, args.size)?;
            state = app.state;
            image
        }
    };
    crate::snapshot::save_png(&image, out)?;
    println!(
        "wrote {} ({}x{}, t = {:.3} s, adapter: {} / {:?})",
        out.display(),
        args.size[0],
        args.size[1],
        state.playback.t_s,
        headless.adapter_info.name,
        headless.adapter_info.backend
    );
    Ok(())
}

/// Opens the window.
pub fn run_window(args: &Args) -> anyhow::Result<()> {
    let mut state = WorkbenchState::open(args.source());
    if let Some(urdf) = &args.robot_model {
        state.set_viewed_robot(Some(urdf));
        if let Some(e) = &state.viewed_robot_error {
            anyhow::bail!("--robot-model {}: {e}", urdf.display());
        }
    }
    if let RobotChoice::Loop(backend) = args.robot.clone() {
        if let Err(e) = state.start_loop(backend) {
            // The window opens anyway; the robot panel shows why.
            state.loop_view.error = Some(e.to_string());
        }
        state.playback.playing = true;
    }
    let options = eframe::NativeOptions {
        viewport: egui::ViewportBuilder::default()
            .with_inner_size([1280.0, 800.0])
            .with_title("Mimic workbench"),
        renderer: eframe::Renderer::Wgpu,
        ..Default::default()
    };
    let exit_after = args.quit_after_s.map(|after_s| crate::app::ExitAfter {
        opened: std::time::Instant::now(),
        after_s,
        report: args.report.clone(),
        closing: false,
    });
    eframe::run_native(
        "Mimic workbench",
        options,
        Box::new(move |cc| {
            let mut app = crate::app::WorkbenchApp::new(cc, state);
            app.exit_after = exit_after;
            Ok(Box::new(app))
        }),
    )
    .map_err(|e| {
        anyhow::anyhow!(
            "cannot open the workbench window ({e}); without a display, run it under Xvfb \
             (`Xvfb :99 & DISPLAY=:99 mimic-workbench`) or render with --snapshot OUT.png"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_parsing() {
        assert_eq!(parse_size("1280x720"), Ok([1280, 720]));
        assert!(parse_size("12x720").is_err());
        assert!(parse_size("abc").is_err());
    }

    #[test]
    fn args_parse() {
        let a = Args::parse_from([
            "mimic-workbench",
            "--clip",
            "x.bvh",
            "--snapshot",
            "o.png",
            "--time",
            "1.5",
            "--size",
            "640x360",
            "--view",
            "overlay",
        ]);
        assert_eq!(a.source(), Source::Clip(PathBuf::from("x.bvh")));
        assert_eq!(a.size, [640, 360]);
        assert_eq!(a.view, SnapshotView::Overlay);
        assert_eq!(
            a.robot,
            RobotChoice::Loop(crate::control::Backend::Sim.into())
        );
        let none = Args::parse_from(["m", "--robot", "none"]);
        assert_eq!(none.robot, RobotChoice::None);
        let mock = Args::parse_from(["m", "--robot", "mock"]);
        assert_eq!(
            mock.robot,
            RobotChoice::Loop(crate::control::Backend::MockLola.into())
        );
        assert!(Args::try_parse_from(["m", "--robot", "fly"]).is_err());
        let remote = Args::parse_from(["m", "--robot", "remote:10.0.0.7:9764"]);
        assert_eq!(
            remote.robot,
            RobotChoice::Loop(crate::control::LoopTarget::Remote(
                "10.0.0.7:9764".parse().unwrap()
            ))
        );
        let e = Args::try_parse_from(["m", "--robot", "remote:nao"]).unwrap_err();
        assert!(e.to_string().contains("IP:PORT"), "{e}");
        assert!(Args::try_parse_from(["m", "--clip", "a", "--session", "b"]).is_err());
    }
}
