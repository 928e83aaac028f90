//! rerun logging: what a tick did, to an `.rrd` file or a live rerun viewer.
//!
//! [`RerunLogger`] takes plain data ([`TickLog`], every field optional, so the runtime
//! pipeline, the simulation pipeline and the workbench fill what they have) and logs it with the
//! rerun SDK. It is also a [`TickObserver`], so `mimic run --rrd FILE` / `--rerun ADDR` and
//! `mimic replay SESSION --rrd FILE` log every tick of the runtime loop or of a replay.
//!
//! # Timelines
//! Every tick is logged at `tick` (sequence: the tick index) and `time_s` (duration: the robot
//! state's clock, seconds).
//!
//! # Entity paths
//! 3D (`world`, right-handed, Z up, metres):
//! * `world/human/joints`, `world/human/bones`, `world/human/feet`: the human's segment origins
//!   (points), one line strip per segment from its parent's origin, heel/toe points. The human
//!   is drawn in its mocap coordinates, shifted once (static transform on `world/human`) so that
//!   its first pelvis stands [`HUMAN_OFFSET_M`] to the left of the robot;
//! * `world/robot/commanded/links`, `world/robot/measured/links`: one box per massive link of
//!   the robot model (forward kinematics of the commanded and measured joints), centred at the
//!   link's centre of mass, rotated with the link, sized from its inertia; `.../bones`: line
//!   strips between the origins of parent and child links; `.../com`: the model's centre of
//!   mass. Unless the caller gives `world_from_torso`, the robot is drawn with the torso upright
//!   above the world origin and its lower sole on `z = 0`;
//! * `world/balance/com/{desired,measured}`, `world/balance/zmp/{desired,measured}` (points;
//!   ZMPs on `z = 0`), `world/balance/support_polygon` (closed line strip on `z = 0`). Without
//!   a measured CoM or ZMP from the caller, the measured CoM is the model's CoM at the measured
//!   joints and the measured ZMP the centre of pressure of the FSRs (sensor frames of the model),
//!   both in the drawing frame above.
//!
//! Time series (`plots/…`, one `Scalars` each): `plots/com_{x,y,z}/{desired,measured}`,
//! `plots/zmp_{x,y}/{desired,measured}` (m); `plots/stance/observed`,
//! `plots/stance/predicted` (stance codes DS 0, LS 1, RS 2; predicted: the target of the next
//! predicted change), `plots/stance/next_change_in_s` (s); `plots/hmm/{primitive,state,phase_s,
//! velocity_factor}`; `plots/safety/mode` (0 tracking, 1 hold, 2 blend to stand, 3 safe stand,
//! 4 recovering, 5 fallen), `plots/safety/stiffness_scale`; `plots/timing/tick_compute_s`.
//!
//! Text logs: `log/stance` (observed stance changes, and the next predicted change whenever it
//! changes), `log/hmm` (recognised primitive changes), `log/safety` (every safety event, level
//! WARN; falls ERROR).
//!
//! Cost: logging allocates (rerun batches the data on its own thread) and is not part of the
//! allocation-free control tick: the runtime calls it after the command is sent.

use std::path::{Path, PathBuf};

use crate::kinematics::{Base, FrameId, JointVec, KinematicsScratch, RobotModel};
use crate::mocap::skeleton::{HumanFrame, Segment};
use crate::mocap::stance::Stance;
use crate::primitives::PredictedChange;
use crate::robot::safety::{SafetyEvent, SafetyEventKind, SafetyMode};
use crate::robot::{FsrReading, JointArray, LOLA_JOINT_NAMES};
use crate::runtime::{RuntimeParams, TickInput, TickObserver, TickOutput};
use crate::spatial::{Iso3, Vec2, Vec3};

/// Where the human is drawn relative to the robot (m, world): to the robot's left.
pub const HUMAN_OFFSET_M: [f64; 3] = [0.0, 1.0, 0.0];

/// Errors of the rerun logger.
#[derive(Debug, thiserror::Error)]
pub enum RerunLogError {
    /// The recording could not be opened (file or viewer connection).
    #[error("cannot open the rerun recording ({target}): {message}")]
    Open {
        /// File or address.
        target: String,
        /// Underlying error.
        message: String,
    },
    /// Neither a file nor an address was given.
    #[error("a rerun sink needs an .rrd file or a viewer address")]
    NoSink,
    /// The robot model for the link poses could not be built.
    #[error("rerun logger robot model: {message}")]
    Model {
        /// Underlying error.
        message: String,
    },
    /// Logging or flushing failed.
    #[error("rerun logging failed: {message}")]
    Log {
        /// Underlying error.
        message: String,
    },
}

/// Where the recording goes.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RerunSink {
    /// An `.rrd` file to write.
    pub rrd: Option<PathBuf>,
    /// A live viewer: `HOST:PORT` or a full `rerun+http://…/proxy` URL.
    pub viewer: Option<String>,
}

impl RerunSink {
    /// From the CLI options `--rrd` and `--rerun`.
    pub fn from_options(rrd: Option<&Path>, viewer: Option<&str>) -> Self {
        Self {
            rrd: rrd.map(Path::to_path_buf),
            viewer: viewer.map(str::to_owned),
        }
    }

    /// A viewer address as a rerun gRPC URL (`HOST:PORT` → `rerun+http://HOST:PORT/proxy`).
    pub fn viewer_url(addr: &str) -> String {
        if addr.contains("://") {
            addr.to_owned()
        } else {
            format!("rerun+http://{addr}/proxy")
        }
    }
}

/// The recognised (or reproduced) primitive.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrimitiveLog {
    /// Index in the database (names from [`RerunLogger::set_primitive_names`]).
    pub index: usize,
    /// HMM state.
    pub state: usize,
    /// Phase (s).
    pub phase_s: f64,
    /// Velocity factor.
    pub velocity_factor: f64,
}

/// One tick's data, all optional: fill what you have.
#[derive(Clone, Copy, Debug, Default)]
pub struct TickLog<'a> {
    /// Tick index (the `tick` timeline).
    pub tick: u64,
    /// Time (s; the `time_s` timeline).
    pub time_s: f64,
    /// The human frame.
    pub human: Option<&'a HumanFrame>,
    /// Commanded joints (rad, LoLA order).
    pub joints_commanded_rad: Option<&'a JointArray>,
    /// Measured joints (rad, LoLA order).
    pub joints_measured_rad: Option<&'a JointArray>,
    /// Measured torso pose in the world (simulator); otherwise the robot is drawn upright on
    /// its lower sole at the origin.
    pub world_from_torso: Option<Iso3>,
    /// FSR reading (for the measured centre of pressure when `zmp_measured_in_world` is not
    /// given).
    pub fsr: Option<&'a FsrReading>,
    /// Desired CoM (m, world).
    pub com_desired_in_world: Option<Vec3>,
    /// Measured CoM (m, world); default: the model's CoM at the measured joints.
    pub com_measured_in_world: Option<Vec3>,
    /// Desired ZMP (m, world, ground plane).
    pub zmp_desired_in_world: Option<Vec2>,
    /// Measured ZMP (m, world); default: the FSR centre of pressure.
    pub zmp_measured_in_world: Option<Vec2>,
    /// Support polygon vertices (m, world, in order).
    pub support_polygon_in_world: Option<&'a [Vec2]>,
    /// Observed human stance.
    pub stance_observed: Option<Stance>,
    /// Predicted (or reproduced) stance changes, in time order.
    pub predicted_changes: &'a [PredictedChange],
    /// Recognised or reproduced primitive.
    pub primitive: Option<PrimitiveLog>,
    /// Safety mode.
    pub safety_mode: Option<SafetyMode>,
    /// Safety stiffness scale.
    pub stiffness_scale: Option<f64>,
    /// Safety events of this tick (also accepted one by one through
    /// [`RerunLogger::log_safety_event`]).
    pub safety_events: &'a [SafetyEvent],
    /// Compute time of the tick (s).
    pub tick_compute_s: Option<f64>,
}

impl<'a> TickLog<'a> {
    /// What the runtime pipeline knows of a tick.
    pub fn from_tick(input: &'a TickInput, output: &'a TickOutput) -> Self {
        let has_human = input.mocap.pose(Segment::Pelvis).is_some();
        let p = &output.primitive;
        let b = &output.balance;
        let v3 = |c: [f64; 3]| Vec3::new(c[0], c[1], c[2]);
        let v2 = |c: [f64; 2]| Vec2::new(c[0], c[1]);
        Self {
            com_desired_in_world: b.active.then(|| v3(b.com_desired_in_world)),
            com_measured_in_world: b.active.then(|| v3(b.com_measured_in_world)),
            zmp_desired_in_world: b.active.then(|| v2(b.zmp_desired_in_world)),
            zmp_measured_in_world: if b.active {
                b.zmp_measured_in_world.map(v2)
            } else {
                None
            },
            tick: output.tick,
            time_s: output.time_s,
            human: has_human.then_some(&input.mocap),
            joints_commanded_rad: Some(&output.command.position_rad),
            joints_measured_rad: Some(&input.robot.joints.position_rad),
            fsr: Some(&input.robot.fsr),
            stance_observed: Some(output.stance),
            predicted_changes: if p.valid { p.changes() } else { &[] },
            primitive: p.valid.then_some(PrimitiveLog {
                index: p.primitive,
                state: p.state,
                phase_s: p.phase_s,
                velocity_factor: p.velocity_factor,
            }),
            safety_mode: Some(output.safety.mode),
            stiffness_scale: Some(output.safety.stiffness_scale),
            ..Self::default()
        }
    }
}

/// A drawable link: frame, box centre in the link frame, half sizes.
#[derive(Clone, Debug)]
struct LinkBox {
    frame: FrameId,
    centre_in_link: Vec3,
    half_size_m: [f32; 3],
}

/// Logs [`TickLog`]s (see the module docs).
pub struct RerunLogger {
    rec: rerun::RecordingStream,
    model: RobotModel,
    scratch: KinematicsScratch,
    q: JointVec,
    /// Per LoLA joint: index in the model's joint vector.
    model_index: [Option<usize>; LOLA_JOINT_NAMES.len()],
    links: Vec<LinkBox>,
    bones: Vec<(FrameId, FrameId)>,
    soles: [Option<FrameId>; 2],
    fsr_frames: [Option<FrameId>; 8],
    primitive_names: Vec<String>,
    human_offset_logged: bool,
    last_stance: Option<Stance>,
    last_next_change: Option<(Stance, Stance)>,
    last_primitive: Option<usize>,
    ticks: u64,
}

impl std::fmt::Debug for RerunLogger {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RerunLogger")
            .field("ticks", &self.ticks)
            .finish_non_exhaustive()
    }
}

fn log_err(e: impl std::fmt::Display) -> RerunLogError {
    RerunLogError::Log {
        message: e.to_string(),
    }
}

fn f3(v: &Vec3) -> [f32; 3] {
    [v.x as f32, v.y as f32, v.z as f32]
}

fn stance_code(s: Stance) -> f64 {
    f64::from(s.code())
}

fn safety_mode_code(m: SafetyMode) -> f64 {
    match m {
        SafetyMode::Tracking => 0.0,
        SafetyMode::DropoutHold => 1.0,
        SafetyMode::BlendToStand => 2.0,
        SafetyMode::SafeStand => 3.0,
        SafetyMode::Recovering => 4.0,
        SafetyMode::Fallen => 5.0,
    }
}

/// Box half sizes (m) of a solid box with the given mass and principal inertia diagonal,
/// clamped to `[0.01, 0.12]`.
fn box_half_sizes(mass_kg: f64, inertia: [f64; 3]) -> [f32; 3] {
    let [ixx, iyy, izz] = inertia;
    let side = |a: f64, b: f64, c: f64| -> f32 {
        // I_a = m/12 (b² + c²) for the other two sides: side_a² = 6 (I_b + I_c - I_a) / m.
        let s2 = 6.0 * (b + c - a) / mass_kg.max(1e-6);
        (0.5 * s2.max(0.0).sqrt()).clamp(0.01, 0.12) as f32
    };
    [
        side(ixx, iyy, izz),
        side(iyy, izz, ixx),
        side(izz, ixx, iyy),
    ]
}

impl RerunLogger {
    /// Open the sink(s) for the bundled NAO V5 model; `application` is the rerun
    /// application id (`mimic-run`, `mimic-replay`, ...: letters, digits, `-`, `_`).
    pub fn new(sink: &RerunSink, application: &'static str) -> Result<Self, RerunLogError> {
        let model = RobotModel::nao_v50().map_err(|e| RerunLogError::Model {
            message: e.to_string(),
        })?;
        Self::with_model(sink, application, model)
    }

    /// Open the sink(s) for `model`.
    pub fn with_model(
        sink: &RerunSink,
        application: &'static str,
        model: RobotModel,
    ) -> Result<Self, RerunLogError> {
        let builder = rerun::RecordingStreamBuilder::new(application);
        let target = format!(
            "{}{}",
            sink.rrd
                .as_ref()
                .map(|p| p.display().to_string())
                .unwrap_or_default(),
            sink.viewer
                .as_ref()
                .map(|a| format!(" {a}"))
                .unwrap_or_default()
        );
        let open = |e: &dyn std::fmt::Display| RerunLogError::Open {
            target: target.clone(),
            message: e.to_string(),
        };
        let rec = match (&sink.rrd, &sink.viewer) {
            (Some(path), None) => builder.save(path).map_err(|e| open(&e))?,
            (None, Some(addr)) => builder
                .connect_grpc_opts(RerunSink::viewer_url(addr))
                .map_err(|e| open(&e))?,
            (Some(path), Some(addr)) => {
                let url = RerunSink::viewer_url(addr);
                let uri = match url.parse::<rerun::external::re_uri::RedapUri>() {
                    Ok(rerun::external::re_uri::RedapUri::Proxy(uri)) => uri,
                    Ok(_) => {
                        return Err(open(
                            &"not a rerun proxy URL (rerun+http://HOST:PORT/proxy)",
                        ))
                    }
                    Err(e) => return Err(open(&e)),
                };
                let file = rerun::sink::FileSink::new(path).map_err(|e| open(&e))?;
                builder
                    .set_sinks((file, rerun::sink::GrpcSink::new(uri)))
                    .map_err(|e| open(&e))?
            }
            (None, None) => return Err(RerunLogError::NoSink),
        };
        let mut model_index = [None; LOLA_JOINT_NAMES.len()];
        for (j, name) in LOLA_JOINT_NAMES.iter().enumerate() {
            if let (Ok(i), Some(slot)) = (model.joint_index(name), model_index.get_mut(j)) {
                *slot = Some(i);
            }
        }
        let mut links = Vec::new();
        let mut bones = Vec::new();
        for (i, frame) in model.frames().iter().enumerate() {
            let Ok(id) = model.frame_id(&frame.name) else {
                continue;
            };
            debug_assert_eq!(id.index(), i);
            let inertial = &frame.inertial;
            if inertial.mass_kg > 1e-4 {
                let d = inertial.inertia_in_link;
                links.push(LinkBox {
                    frame: id,
                    centre_in_link: inertial.com_in_link,
                    half_size_m: box_half_sizes(
                        inertial.mass_kg,
                        [d[(0, 0)], d[(1, 1)], d[(2, 2)]],
                    ),
                });
            }
            if let Some(parent) = frame.parent {
                let is_sensor = frame.name.ends_with("_frame") || frame.name == "gaze";
                if !is_sensor {
                    bones.push((parent, id));
                }
            }
        }
        let soles = [model.frame_id("l_sole").ok(), model.frame_id("r_sole").ok()];
        let fsr_names = [
            "LFsrFL_frame",
            "LFsrFR_frame",
            "LFsrRL_frame",
            "LFsrRR_frame",
            "RFsrFL_frame",
            "RFsrFR_frame",
            "RFsrRL_frame",
            "RFsrRR_frame",
        ];
        let fsr_frames = fsr_names.map(|n| model.frame_id(n).ok());
        let logger = Self {
            rec,
            scratch: KinematicsScratch::new(&model),
            q: model.neutral(),
            model_index,
            links,
            bones,
            soles,
            fsr_frames,
            model,
            primitive_names: Vec::new(),
            human_offset_logged: false,
            last_stance: None,
            last_next_change: None,
            last_primitive: None,
            ticks: 0,
        };
        logger
            .rec
            .log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())
            .map_err(log_err)?;
        Ok(logger)
    }

    /// Names of the primitives (database order), for the text log.
    pub fn set_primitive_names(&mut self, names: impl IntoIterator<Item = String>) {
        self.primitive_names = names.into_iter().collect();
    }

    /// Ticks logged.
    pub fn ticks(&self) -> u64 {
        self.ticks
    }

    fn set_time(&self, tick: u64, time_s: f64) {
        self.rec
            .set_time_sequence("tick", i64::try_from(tick).unwrap_or(i64::MAX));
        self.rec.set_duration_secs("time_s", time_s);
    }

    fn scalar(&self, path: &str, value: f64) -> Result<(), RerunLogError> {
        if !value.is_finite() {
            return Ok(());
        }
        self.rec
            .log(path, &rerun::Scalars::single(value))
            .map_err(log_err)
    }

    fn text(&self, path: &str, text: String, level: &str) -> Result<(), RerunLogError> {
        self.rec
            .log(path, &rerun::TextLog::new(text).with_level(level))
            .map_err(log_err)
    }

    /// Log one safety event (at the current time of the logger's thread).
    pub fn log_safety_event(&mut self, event: &SafetyEvent) -> Result<(), RerunLogError> {
        let level = match event.kind {
            SafetyEventKind::FallDetected => rerun::TextLogLevel::ERROR,
            _ => rerun::TextLogLevel::WARN,
        };
        let joint = event
            .joint
            .and_then(|j| LOLA_JOINT_NAMES.get(j))
            .map(|n| format!(" {n}"))
            .unwrap_or_default();
        self.text(
            "log/safety",
            format!(
                "#{} {:.3} s: {}{joint} ({})",
                event.seq,
                event.time_s,
                event.kind.name(),
                event.value
            ),
            level,
        )
    }

    /// Forward kinematics of LoLA-order joints; the base is `world_from_torso`, or the torso
    /// upright above the origin with the lower sole on z = 0. `false` if FK failed.
    fn robot_fk(&mut self, joints: &JointArray, world_from_torso: Option<Iso3>) -> bool {
        let q = self.q.as_mut_slice();
        for (j, v) in joints.iter().enumerate() {
            if let Some(slot) = self
                .model_index
                .get(j)
                .copied()
                .flatten()
                .and_then(|i| q.get_mut(i))
            {
                *slot = *v;
            }
        }
        let base = Base::new(
            self.model.root(),
            world_from_torso.unwrap_or_else(Iso3::identity),
        );
        if self
            .model
            .forward_kinematics(&self.q, &base, &mut self.scratch)
            .is_err()
        {
            return false;
        }
        if world_from_torso.is_none() {
            let lowest = self
                .soles
                .iter()
                .flatten()
                .filter_map(|s| self.scratch.position_in_world(*s).ok())
                .map(|p| p.z)
                .fold(f64::INFINITY, f64::min);
            if lowest.is_finite() {
                let lifted = Iso3::translation(0.0, 0.0, -lowest);
                let base = Base::new(self.model.root(), lifted);
                if self
                    .model
                    .forward_kinematics(&self.q, &base, &mut self.scratch)
                    .is_err()
                {
                    return false;
                }
            }
        }
        true
    }

    /// Draw the robot after [`Self::robot_fk`] under `prefix`; returns its CoM.
    fn log_robot(&mut self, prefix: &str) -> Result<Option<Vec3>, RerunLogError> {
        let mut centres = Vec::with_capacity(self.links.len());
        let mut halves = Vec::with_capacity(self.links.len());
        let mut quats = Vec::with_capacity(self.links.len());
        for link in &self.links {
            let Ok(pose) = self.scratch.world_from_frame(link.frame) else {
                continue;
            };
            centres.push(f3(
                &(pose * nalgebra::Point3::from(link.centre_in_link)).coords
            ));
            halves.push(link.half_size_m);
            let q = pose.rotation.coords;
            quats.push(rerun::Quaternion::from_xyzw([
                q.x as f32, q.y as f32, q.z as f32, q.w as f32,
            ]));
        }
        self.rec
            .log(
                format!("{prefix}/links"),
                &rerun::Boxes3D::from_centers_and_half_sizes(centres, halves)
                    .with_quaternions(quats),
            )
            .map_err(log_err)?;
        let strips: Vec<[[f32; 3]; 2]> = self
            .bones
            .iter()
            .filter_map(|(a, b)| {
                let pa = self.scratch.position_in_world(*a).ok()?;
                let pb = self.scratch.position_in_world(*b).ok()?;
                Some([f3(&pa), f3(&pb)])
            })
            .collect();
        self.rec
            .log(format!("{prefix}/bones"), &rerun::LineStrips3D::new(strips))
            .map_err(log_err)?;
        let com = self.model.center_of_mass(&mut self.scratch).ok();
        if let Some(c) = com {
            self.rec
                .log(
                    format!("{prefix}/com"),
                    &rerun::Points3D::new([f3(&c)]).with_radii([0.015]),
                )
                .map_err(log_err)?;
        }
        Ok(com)
    }

    /// Centre of pressure of the FSRs after [`Self::robot_fk`] (ground plane).
    fn fsr_cop(&self, fsr: &FsrReading) -> Option<Vec2> {
        let values = fsr.as_array();
        let mut sum = Vec2::zeros();
        let mut w = 0.0;
        for (frame, v) in self.fsr_frames.iter().zip(values) {
            let (Some(frame), true) = (frame, v.is_finite() && v > 0.0) else {
                continue;
            };
            let p = self.scratch.position_in_world(*frame).ok()?;
            sum += Vec2::new(p.x, p.y) * v;
            w += v;
        }
        (w > 0.05).then(|| sum / w)
    }

    fn log_human(&mut self, frame: &HumanFrame) -> Result<(), RerunLogError> {
        if !self.human_offset_logged {
            if let Some(p) = frame.position(Segment::Pelvis) {
                let shift = Vec3::from(HUMAN_OFFSET_M) - Vec3::new(p.x, p.y, 0.0);
                self.rec
                    .log_static(
                        "world/human",
                        &rerun::Transform3D::from_translation(f3(&shift)),
                    )
                    .map_err(log_err)?;
                self.human_offset_logged = true;
            }
        }
        let joints: Vec<[f32; 3]> = Segment::ALL
            .iter()
            .filter_map(|s| frame.position(*s))
            .map(|p| f3(&p))
            .collect();
        self.rec
            .log(
                "world/human/joints",
                &rerun::Points3D::new(joints).with_radii([0.02]),
            )
            .map_err(log_err)?;
        let bones: Vec<[[f32; 3]; 2]> = Segment::ALL
            .iter()
            .filter_map(|s| {
                let child = frame.position(*s)?;
                let parent = frame.position(s.parent()?)?;
                Some([f3(&parent), f3(&child)])
            })
            .collect();
        self.rec
            .log("world/human/bones", &rerun::LineStrips3D::new(bones))
            .map_err(log_err)?;
        let feet: Vec<[f32; 3]> = frame
            .feet
            .iter()
            .flatten()
            .flat_map(|f| [f3(&f.heel_in_world), f3(&f.toe_in_world)])
            .collect();
        self.rec
            .log(
                "world/human/feet",
                &rerun::Points3D::new(feet).with_radii([0.015]),
            )
            .map_err(log_err)
    }

    fn log_point(&self, path: &str, p: [f32; 3], rgb: [u8; 3]) -> Result<(), RerunLogError> {
        self.rec
            .log(
                path,
                &rerun::Points3D::new([p])
                    .with_radii([0.012])
                    .with_colors([rerun::Color::from_rgb(rgb[0], rgb[1], rgb[2])]),
            )
            .map_err(log_err)
    }

    /// Log one tick.
    pub fn log_tick(&mut self, log: &TickLog<'_>) -> Result<(), RerunLogError> {
        self.set_time(log.tick, log.time_s);
        if let Some(h) = log.human {
            self.log_human(h)?;
        }
        if let Some(q) = log.joints_commanded_rad {
            if self.robot_fk(q, log.world_from_torso) {
                self.log_robot("world/robot/commanded")?;
            }
        }
        let mut com_measured = log.com_measured_in_world;
        let mut zmp_measured = log.zmp_measured_in_world;
        if let Some(q) = log.joints_measured_rad {
            if self.robot_fk(q, log.world_from_torso) {
                let com = self.log_robot("world/robot/measured")?;
                com_measured = com_measured.or(com);
                if zmp_measured.is_none() {
                    zmp_measured = log.fsr.and_then(|f| self.fsr_cop(f));
                }
            }
        }
        const DESIRED: [u8; 3] = [60, 140, 255];
        const MEASURED: [u8; 3] = [255, 140, 40];
        for (name, value, rgb) in [
            ("desired", log.com_desired_in_world, DESIRED),
            ("measured", com_measured, MEASURED),
        ] {
            if let Some(c) = value {
                self.log_point(&format!("world/balance/com/{name}"), f3(&c), rgb)?;
                self.scalar(&format!("plots/com_x/{name}"), c.x)?;
                self.scalar(&format!("plots/com_y/{name}"), c.y)?;
                self.scalar(&format!("plots/com_z/{name}"), c.z)?;
            }
        }
        for (name, value, rgb) in [
            ("desired", log.zmp_desired_in_world, DESIRED),
            ("measured", zmp_measured, MEASURED),
        ] {
            if let Some(z) = value {
                self.log_point(
                    &format!("world/balance/zmp/{name}"),
                    [z.x as f32, z.y as f32, 0.0],
                    rgb,
                )?;
                self.scalar(&format!("plots/zmp_x/{name}"), z.x)?;
                self.scalar(&format!("plots/zmp_y/{name}"), z.y)?;
            }
        }
        if let Some(poly) = log.support_polygon_in_world {
            let mut strip: Vec<[f32; 3]> =
                poly.iter().map(|v| [v.x as f32, v.y as f32, 0.0]).collect();
            if let Some(first) = strip.first().copied() {
                strip.push(first);
            }
            self.rec
                .log(
                    "world/balance/support_polygon",
                    &rerun::LineStrips3D::new([strip]),
                )
                .map_err(log_err)?;
        }
        if let Some(s) = log.stance_observed {
            self.scalar("plots/stance/observed", stance_code(s))?;
            if self.last_stance != Some(s) {
                if let Some(prev) = self.last_stance {
                    self.text(
                        "log/stance",
                        format!(
                            "{:.3} s observed {} -> {}",
                            log.time_s,
                            prev.name(),
                            s.name()
                        ),
                        rerun::TextLogLevel::INFO,
                    )?;
                }
                self.last_stance = Some(s);
            }
        }
        if let Some(c) = log.predicted_changes.first() {
            self.scalar("plots/stance/predicted", stance_code(c.to))?;
            self.scalar("plots/stance/next_change_in_s", c.ahead_s)?;
            if self.last_next_change != Some((c.from, c.to)) {
                self.text(
                    "log/stance",
                    format!(
                        "{:.3} s predicted {} -> {} in {:.3} s",
                        log.time_s,
                        c.from.name(),
                        c.to.name(),
                        c.ahead_s
                    ),
                    rerun::TextLogLevel::DEBUG,
                )?;
                self.last_next_change = Some((c.from, c.to));
            }
        }
        if let Some(p) = log.primitive {
            self.scalar("plots/hmm/primitive", p.index as f64)?;
            self.scalar("plots/hmm/state", p.state as f64)?;
            self.scalar("plots/hmm/phase_s", p.phase_s)?;
            self.scalar("plots/hmm/velocity_factor", p.velocity_factor)?;
            if self.last_primitive != Some(p.index) {
                let name = self
                    .primitive_names
                    .get(p.index)
                    .cloned()
                    .unwrap_or_else(|| format!("primitive {}", p.index));
                self.text(
                    "log/hmm",
                    format!("{:.3} s primitive {name}", log.time_s),
                    rerun::TextLogLevel::INFO,
                )?;
                self.last_primitive = Some(p.index);
            }
        }
        if let Some(m) = log.safety_mode {
            self.scalar("plots/safety/mode", safety_mode_code(m))?;
        }
        if let Some(s) = log.stiffness_scale {
            self.scalar("plots/safety/stiffness_scale", s)?;
        }
        if let Some(t) = log.tick_compute_s {
            self.scalar("plots/timing/tick_compute_s", t)?;
        }
        for e in log.safety_events {
            self.log_safety_event(e)?;
        }
        self.ticks += 1;
        Ok(())
    }

    /// Flush everything to the sink(s) and close.
    pub fn finish(self) -> Result<u64, RerunLogError> {
        self.rec.flush_blocking().map_err(log_err)?;
        Ok(self.ticks)
    }
}

impl TickObserver for RerunLogger {
    fn on_params(&mut self, tick: u64, params: &RuntimeParams) -> std::io::Result<()> {
        let text = format!(
            "tick {tick}: parameters{} imitation_gain {} command_stiffness {}",
            params
                .mode
                .map(|m| format!(" mode {}", m.name()))
                .unwrap_or_default(),
            params.imitation_gain,
            params.command_stiffness
        );
        self.text("log/params", text, rerun::TextLogLevel::INFO)
            .map_err(std::io::Error::other)
    }

    fn on_tick(&mut self, input: &TickInput, output: &TickOutput) -> std::io::Result<()> {
        self.log_tick(&TickLog::from_tick(input, output))
            .map_err(std::io::Error::other)
    }

    fn on_safety_event(&mut self, event: &SafetyEvent) -> std::io::Result<()> {
        self.log_safety_event(event).map_err(std::io::Error::other)
    }
}
