//! [`SimulatedNao`]: a physics-simulated robot behind [`RobotInterface`].
//!
//! One [`RobotInterface::wait_for_state`] advances the physics by one control tick
//! ([`SimConfig::control_dt_s`], `n` physics steps of [`SimConfig::physics_dt_s`]) with the
//! servos driven by the last command, then returns the new state (the first call returns the
//! initial state at t = 0 without stepping). Exactly one [`RobotInterface::send_command`] answers
//! each state; a skipped answer repeats the last command (counted in
//! [`LinkStats::auto_replies`]), a second answer is refused
//! ([`RobotError::CommandWithoutState`]), as with LoLA.
//!
//! Joints are in the LoLA order; a LoLA joint missing from the model reads 0 and ignores its
//! command. Ground truth (torso pose, centre of mass, sole forces, centre of pressure) is
//! available for tests; [`SimulatedNao::push`] applies a force to the torso for a while.

use nalgebra as na;

use super::sensors::{
    distribute_to_fsr, fsr_positions, specific_force_in_torso, torso_angles_rad, NoiseRng,
};
use super::world::{from_rvec, to_rvec, RobotWorld};
use super::{SimConfig, SimError};
use crate::kinematics::{JointVec, RobotModel};
use crate::robot::{
    nao_stand_pose, Capabilities, FootFsr, FsrReading, GroundTruth, JointArray, LinkStats,
    RobotCommand, RobotError, RobotInterface, RobotState, JOINT_COUNT, LOLA_JOINT_NAMES,
    STANDARD_GRAVITY_MPS2,
};
use crate::spatial::{Iso3, Vec2, Vec3};

/// A force applied to the torso origin for a while.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Push {
    /// Force in world axes (N).
    pub force_in_world: Vec3,
    /// Simulated time at which it stops (s).
    pub until_s: f64,
}

/// Per-sole contact sums over one control tick.
#[derive(Debug, Clone, Copy, Default)]
struct SoleAccumulator {
    impulse_n_s: f64,
    moment_x: f64,
    moment_y: f64,
}

/// The simulated robot.
#[derive(Debug)]
pub struct SimulatedNao {
    /// The model and pose the robot was built from (a respawn rebuilds it from them).
    model: RobotModel,
    initial_rad: JointArray,
    world: RobotWorld,
    config: SimConfig,
    substeps: usize,
    /// For each LoLA index, the simulated joint slot.
    lola_slot: [Option<usize>; JOINT_COUNT],
    state: RobotState,
    command: RobotCommand,
    previous_target: JointArray,
    have_command: bool,
    reply_owed: bool,
    started: bool,
    time_s: f64,
    physics_steps: u64,
    stats: LinkStats,
    rng: NoiseRng,
    push: Option<Push>,
    torso_body: usize,
    imu_in_body: Iso3,
    imu_velocity_in_world: Vec3,
    sole_force_n: [f64; 2],
    cop_in_sole: [[f64; 2]; 2],
    accum: [SoleAccumulator; 2],
}

impl SimulatedNao {
    /// A simulated robot of `model` standing at `initial_rad` (LoLA order) with both soles
    /// on the ground; the servos hold `initial_rad` at full stiffness until the first command.
    ///
    /// # Errors
    /// [`SimError`] for a bad configuration, a model without soles, torso or IMU frame.
    pub fn new(
        model: &RobotModel,
        config: SimConfig,
        initial_rad: &JointArray,
    ) -> Result<Self, SimError> {
        let substeps = config.validate()?;
        let mut q0 = JointVec::zeros(model);
        let mut lola_model = [None; JOINT_COUNT];
        for (i, name) in LOLA_JOINT_NAMES.iter().enumerate() {
            if let Ok(mi) = model.joint_index(name) {
                let v = initial_rad.get(i).copied().unwrap_or(0.0);
                q0.set(mi, v)?;
                if let Some(s) = lola_model.get_mut(i) {
                    *s = Some(mi);
                }
            }
        }
        model.clamp_to_limits(&mut q0);
        let world = RobotWorld::build(model, &q0, &config)?;
        let mut lola_slot = [None; JOINT_COUNT];
        for (slot, mi) in lola_slot.iter_mut().zip(lola_model) {
            *slot = mi.and_then(|mi| world.joint_of_model_index.get(mi).copied().flatten());
        }
        let torso = model
            .frame_id(&config.torso_frame)
            .map_err(|_| SimError::MissingFrame {
                frame: config.torso_frame.clone(),
            })?;
        let imu = model
            .frame_id(&config.imu_frame)
            .map_err(|_| SimError::MissingFrame {
                frame: config.imu_frame.clone(),
            })?;
        let (torso_body, body_from_torso) =
            world
                .frame_body
                .get(torso.index())
                .cloned()
                .ok_or(SimError::MissingFrame {
                    frame: config.torso_frame.clone(),
                })?;
        let (imu_body, body_from_imu) =
            world
                .frame_body
                .get(imu.index())
                .cloned()
                .ok_or(SimError::MissingFrame {
                    frame: config.imu_frame.clone(),
                })?;
        if imu_body != torso_body || body_from_torso.translation.vector.norm() > 1e-9 {
            return Err(SimError::MissingFrame {
                frame: config.imu_frame.clone(),
            });
        }
        let command = RobotCommand {
            position_rad: *initial_rad,
            stiffness: [1.0; JOINT_COUNT],
            ..RobotCommand::default()
        };
        let rng = NoiseRng::new(config.noise.seed);
        let mut sim = Self {
            model: model.clone(),
            initial_rad: *initial_rad,
            world,
            config,
            substeps,
            lola_slot,
            state: RobotState::default(),
            command,
            previous_target: *initial_rad,
            have_command: false,
            reply_owed: false,
            started: false,
            time_s: 0.0,
            physics_steps: 0,
            stats: LinkStats::default(),
            rng,
            push: None,
            torso_body,
            imu_in_body: body_from_imu,
            imu_velocity_in_world: Vec3::zeros(),
            sole_force_n: [0.0; 2],
            cop_in_sole: [[0.0; 2]; 2],
            accum: [SoleAccumulator::default(); 2],
        };
        sim.apply_command_to_servos(false);
        sim.imu_velocity_in_world = sim.imu_velocity();
        sim.state
            .identity
            .update_from(["SIM", "mimic-sim", "SIM", "mimic-sim"]);
        sim.state.battery.charge_fraction = 1.0;
        sim.read_sensors_with_accel(Vec3::zeros());
        Ok(sim)
    }

    /// Puts the robot back where it was built, standing in its initial pose with the servos
    /// holding it (after a fall: the workbench's reset); its clock and cycle count go on,
    /// and the state it answers now is the fresh robot's.
    ///
    /// # Errors
    /// As [`SimulatedNao::new`] (the configuration was valid at construction).
    pub fn respawn(&mut self) -> Result<(), SimError> {
        let mut fresh = Self::new(&self.model, self.config.clone(), &self.initial_rad)?;
        fresh.time_s = self.time_s;
        fresh.physics_steps = self.physics_steps;
        fresh.stats = self.stats;
        fresh.started = self.started;
        fresh.reply_owed = self.reply_owed;
        fresh.state.cycle = self.state.cycle;
        fresh.state.time_s = self.state.time_s;
        *self = fresh;
        Ok(())
    }

    /// The bundled NAO V5 in [`nao_stand_pose`].
    ///
    /// # Errors
    /// As [`SimulatedNao::new`], and kinematics errors loading the bundled URDF.
    pub fn nao_v50(config: SimConfig) -> Result<Self, SimError> {
        let model = RobotModel::nao_v50()?;
        Self::new(&model, config, &nao_stand_pose())
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.config
    }

    /// The rapier world and the body mapping.
    pub fn world(&self) -> &RobotWorld {
        &self.world
    }

    /// Simulated time (s).
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Physics steps taken so far.
    pub fn physics_steps(&self) -> u64 {
        self.physics_steps
    }

    /// The last state (also what `wait_for_state` returned).
    pub fn state(&self) -> &RobotState {
        &self.state
    }

    /// The command the servos follow (the last one sent, or the initial hold).
    pub fn command(&self) -> &RobotCommand {
        &self.command
    }

    /// Applies `force_in_world` (N) to the torso origin for `duration_s` from now.
    pub fn push(&mut self, force_in_world: Vec3, duration_s: f64) {
        self.push = Some(Push {
            force_in_world,
            until_s: self.time_s + duration_s.max(0.0),
        });
    }

    /// True torso pose `world_from_torso`.
    pub fn world_from_torso(&self) -> Iso3 {
        self.world
            .world_from_body(self.torso_body)
            .unwrap_or_else(Iso3::identity)
    }

    /// True whole-body centre of mass (world, m).
    pub fn center_of_mass_in_world(&self) -> Vec3 {
        self.world.center_of_mass()
    }

    /// True normal force on each sole `[left, right]` over the last tick (N).
    pub fn sole_force_n(&self) -> [f64; 2] {
        self.sole_force_n
    }

    /// True `world_from_sole` of each sole `[left, right]`.
    pub fn world_from_sole(&self) -> [Iso3; 2] {
        let mut out = [Iso3::identity(); 2];
        for (k, o) in out.iter_mut().enumerate() {
            let (Some(b), Some(s)) = (
                self.world.sole_bodies.get(k),
                self.world.body_from_sole.get(k),
            ) else {
                continue;
            };
            if let Some(w) = self.world.world_from_body(*b) {
                *o = w * s;
            }
        }
        out
    }

    /// True centre of pressure (world XY) over the last tick; `None` without contact.
    pub fn cop_in_world(&self) -> Option<Vec2> {
        crate::robot::pressure_centre(self.sole_force_n, self.sole_cop_in_world(), [true; 2])
    }

    /// Each sole's true centre of pressure (world XY) over the last tick; `None` for a sole
    /// without contact.
    pub fn sole_cop_in_world(&self) -> [Option<Vec2>; 2] {
        let soles = self.world_from_sole();
        let mut out = [None; 2];
        for (k, o) in out.iter_mut().enumerate() {
            if let (Some(&f), Some(cop), Some(w)) = (
                self.sole_force_n.get(k),
                self.cop_in_sole.get(k),
                soles.get(k),
            ) {
                if f > 0.0 {
                    let p = w * na::Point3::new(cop[0], cop[1], 0.0);
                    *o = Some(Vec2::new(p.x, p.y));
                }
            }
        }
        out
    }

    /// True when the torso is lower than [`SimConfig::fall_torso_height_m`] or tilted more than
    /// [`SimConfig::fall_tilt_rad`].
    pub fn has_fallen(&self) -> bool {
        let t = self.world_from_torso();
        let up = t.rotation * Vec3::z();
        let tilt = up.z.clamp(-1.0, 1.0).acos();
        t.translation.vector.z < self.config.fall_torso_height_m || tilt > self.config.fall_tilt_rad
    }

    fn imu_velocity(&self) -> Vec3 {
        let Some(b) = self.world.bodies.get(self.torso_body) else {
            return Vec3::zeros();
        };
        let Some(rb) = self.world.physics.bodies.get(b.handle) else {
            return Vec3::zeros();
        };
        let p = self
            .world
            .world_from_body(self.torso_body)
            .unwrap_or_else(Iso3::identity)
            * na::Point3::from(self.imu_in_body.translation.vector);
        from_rvec(rb.velocity_at_point(to_rvec(&p.coords)))
    }

    /// Writes the command's targets, velocities and torque limits into the motors.
    fn apply_command_to_servos(&mut self, feedforward: bool) {
        let dt = self.config.control_dt_s;
        for (i, slot) in self.lola_slot.iter().enumerate() {
            let Some(slot) = *slot else { continue };
            let Some(j) = self.world.joints.get(slot) else {
                continue;
            };
            let raw = self.command.position_rad.get(i).copied().unwrap_or(0.0);
            let target = if raw.is_finite() {
                raw.clamp(j.position_min, j.position_max)
            } else {
                self.previous_target.get(i).copied().unwrap_or(0.0)
            };
            let stiffness = self
                .command
                .stiffness
                .get(i)
                .copied()
                .filter(|s| s.is_finite())
                .unwrap_or(0.0)
                .clamp(0.0, 1.0);
            let previous = self.previous_target.get(i).copied().unwrap_or(target);
            let target_vel = if feedforward && self.config.velocity_feedforward {
                (target - previous) / dt
            } else {
                0.0
            };
            let max_torque = j.effort_max_nm * stiffness;
            self.world.set_servo(slot, target, target_vel, max_torque);
            if let Some(p) = self.previous_target.get_mut(i) {
                *p = target;
            }
        }
    }

    /// One control tick of physics.
    fn step_tick(&mut self) {
        self.accum = [SoleAccumulator::default(); 2];
        let v_start = self.imu_velocity();
        let torso_handle = self.world.bodies.get(self.torso_body).map(|b| b.handle);
        for _ in 0..self.substeps {
            if let Some(h) = torso_handle {
                if let Some(rb) = self.world.physics.bodies.get_mut(h) {
                    rb.reset_forces(false);
                    if let Some(p) = self.push {
                        if self.time_s < p.until_s {
                            rb.add_force(to_rvec(&p.force_in_world), true);
                        }
                    }
                }
            }
            self.world.physics.step();
            self.world.keep_ground_under_robot();
            self.physics_steps += 1;
            self.time_s += self.config.physics_dt_s;
            self.accumulate_contacts();
        }
        if self.push.is_some_and(|p| self.time_s >= p.until_s) {
            self.push = None;
            if let Some(rb) = torso_handle.and_then(|h| self.world.physics.bodies.get_mut(h)) {
                rb.reset_forces(false);
            }
        }
        let tick = self.config.control_dt_s;
        let v_end = self.imu_velocity();
        let accel = (v_end - v_start) / tick;
        self.imu_velocity_in_world = v_end;
        for k in 0..2 {
            let (Some(a), Some(f), Some(c)) = (
                self.accum.get(k),
                self.sole_force_n.get_mut(k),
                self.cop_in_sole.get_mut(k),
            ) else {
                continue;
            };
            *f = a.impulse_n_s / tick;
            *c = if a.impulse_n_s > 1e-12 {
                [a.moment_x / a.impulse_n_s, a.moment_y / a.impulse_n_s]
            } else {
                [0.0, 0.0]
            };
        }
        self.read_sensors_with_accel(accel);
    }

    /// Adds this physics step's sole contact impulses and their moments (sole frame).
    fn accumulate_contacts(&mut self) {
        let physics = &self.world.physics;
        for k in 0..2 {
            let (Some(&collider), Some(body_from_sole), Some(acc)) = (
                self.world.sole_colliders.get(k),
                self.world.body_from_sole.get(k),
                self.accum.get_mut(k),
            ) else {
                continue;
            };
            let Some(col) = physics.colliders.get(collider) else {
                continue;
            };
            let body_from_collider = col
                .position_wrt_parent()
                .map(super::world::from_rpose)
                .unwrap_or_else(Iso3::identity);
            let sole_from_collider = body_from_sole.inverse() * body_from_collider;
            for pair in physics.narrow_phase.contact_pairs_with(collider) {
                let foot_is_first = pair.collider1 == collider;
                for manifold in pair.solver_manifolds() {
                    for pt in &manifold.points {
                        let impulse = pt.data.impulse;
                        if impulse <= 0.0 {
                            continue;
                        }
                        let local = if foot_is_first {
                            pt.local_p1
                        } else {
                            pt.local_p2
                        };
                        let p = sole_from_collider * na::Point3::from(from_rvec(local));
                        acc.impulse_n_s += impulse;
                        acc.moment_x += impulse * p.x;
                        acc.moment_y += impulse * p.y;
                    }
                }
            }
        }
    }

    /// Fills the state from the world (joints, FSRs, IMU), with noise.
    fn read_sensors_with_accel(&mut self, accel_in_world: Vec3) {
        let noise = self.config.noise;
        for (i, slot) in self.lola_slot.iter().enumerate() {
            let q = slot
                .and_then(|s| self.world.joint_position_velocity(s))
                .map(|(q, _)| q)
                .unwrap_or(0.0);
            let n = self.rng.sample(noise.joint_sd_rad);
            if let Some(p) = self.state.joints.position_rad.get_mut(i) {
                *p = q + n;
            }
            if let (Some(s), Some(c)) = (
                self.state.joints.stiffness.get_mut(i),
                self.command.stiffness.get(i),
            ) {
                *s = c.clamp(0.0, 1.0);
            }
        }
        self.state.joints.temperature_c = [30.0; JOINT_COUNT];
        let mut feet = [FootFsr::default(); 2];
        for (k, foot) in feet.iter_mut().enumerate() {
            let f = self.sole_force_n.get(k).copied().unwrap_or(0.0);
            let cop = self.cop_in_sole.get(k).copied().unwrap_or([0.0; 2]);
            let positions = fsr_positions(&self.config.fsr, k == 0);
            let split = distribute_to_fsr(f, cop, &positions);
            let mut kg = [0.0; 4];
            for (o, v) in kg.iter_mut().zip(split) {
                *o = (v / STANDARD_GRAVITY_MPS2 + self.rng.sample(noise.fsr_sd_kg)).max(0.0);
            }
            *foot = FootFsr::from_array(kg);
        }
        self.state.fsr = FsrReading {
            left: feet[0],
            right: feet[1],
        };
        let world_from_torso = self.world_from_torso();
        let rot = world_from_torso.rotation;
        let omega_world = self
            .world
            .bodies
            .get(self.torso_body)
            .and_then(|b| self.world.physics.bodies.get(b.handle))
            .map(|rb| from_rvec(rb.angvel()))
            .unwrap_or_else(Vec3::zeros);
        let gyro = rot.inverse() * omega_world;
        let acc = specific_force_in_torso(&rot, &accel_in_world, self.config.gravity_m_s2);
        let angles = torso_angles_rad(&rot);
        let imu = &mut self.state.imu;
        for (k, (a, g)) in imu
            .accelerometer_mps2
            .iter_mut()
            .zip(imu.gyroscope_radps.iter_mut())
            .enumerate()
        {
            *a = acc[k] + self.rng.sample(noise.accelerometer_sd_mps2);
            *g = gyro[k] + self.rng.sample(noise.gyroscope_sd_radps);
        }
        for (o, v) in imu.torso_angles_rad.iter_mut().zip(angles) {
            *o = v + self.rng.sample(noise.torso_angle_sd_rad);
        }
        self.state.time_s = self.time_s;
    }
}

impl RobotInterface for SimulatedNao {
    fn wait_for_state(&mut self) -> Result<&RobotState, RobotError> {
        if self.started {
            if self.reply_owed {
                // One command per state: repeat the last one.
                self.stats.auto_replies += 1;
                self.stats.commands_sent += 1;
                self.apply_command_to_servos(true);
            }
            self.step_tick();
            self.state.cycle += 1;
            self.stats.last_inter_arrival_s = self.config.control_dt_s;
            self.stats.max_inter_arrival_s = self.config.control_dt_s;
        } else {
            self.started = true;
        }
        self.stats.states_received += 1;
        self.reply_owed = true;
        Ok(&self.state)
    }

    fn send_command(&mut self, command: &RobotCommand) -> Result<(), RobotError> {
        if !self.reply_owed {
            self.stats.rejected_commands += 1;
            return Err(RobotError::CommandWithoutState {
                cycle: self.state.cycle,
            });
        }
        self.command = *command;
        self.apply_command_to_servos(self.have_command);
        self.have_command = true;
        self.reply_owed = false;
        self.stats.commands_sent += 1;
        Ok(())
    }

    fn capabilities(&self) -> Capabilities {
        Capabilities {
            joints: true,
            fsr: true,
            imu: true,
            battery: false,
            sonar: false,
            touch: false,
            leds: false,
        }
    }

    fn nominal_cycle_s(&self) -> f64 {
        self.config.control_dt_s
    }

    fn link_stats(&self) -> LinkStats {
        self.stats
    }

    fn respawn(&mut self) -> Result<Option<&RobotState>, RobotError> {
        SimulatedNao::respawn(self).map_err(|e| RobotError::Respawn {
            message: e.to_string(),
        })?;
        Ok(Some(&self.state))
    }

    fn ground_truth(&self) -> Option<GroundTruth> {
        let torso = self.world_from_torso();
        let up = torso.rotation * Vec3::z();
        Some(GroundTruth {
            sole_force_n: self.sole_force_n,
            cop_in_world: self.cop_in_world(),
            sole_cop_in_world: self.sole_cop_in_world(),
            world_from_sole: self.world_from_sole(),
            world_from_torso: torso,
            com_in_world: self.center_of_mass_in_world(),
            torso_tilt_rad: up.z.clamp(-1.0, 1.0).acos(),
            fallen: self.has_fallen(),
        })
    }
}
