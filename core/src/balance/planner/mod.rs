//! Stance-phase ZMP/CoM planner (source paper §3.3).
//!
//! Per control tick it takes the human's stance, the mapped CoM target (the human pelvis,
//! scaled to the robot: x/y on the ground, z the desired CoM height), the robot's foot poses and,
//! when a predictor runs, the predicted future human stance changes; it returns the desired ZMP,
//! the desired CoM (position/velocity/acceleration) and the robot's own stance, i.e. when the
//! robot may lift which foot.
//!
//! Phases:
//! * **single support** (robot): desired ZMP at the centre of the support sole (optionally moved
//!   inwards / forwards by [`PlannerParams::single_support_zmp_inward_m`] and `_forward_m`);
//! * **double support**: the CoM target projected onto the segment between the two sole
//!   centres, clamped to the nearer centre at its ends; ZMP = CoM (quasi-static). The CoM
//!   follows this target *directly* (phase [`PlannerPhase::Direct`]) through a critically damped
//!   third-order filter (bandwidth [`PlannerParams::direct_bandwidth_hz`]), so position, velocity
//!   and acceleration stay continuous: SS→DS is imitated directly;
//! * **DS→SS**: the ZMP must reach the new support foot *before* the robot lifts the other foot,
//!   so the step goes through the preview controller ([`PlannerPhase::Preview`]): the
//!   reference window (a preallocated [`ZmpRefRing`] of `N + 1` samples) holds the DS target until
//!   `lift time - zmp_lead_s` and the support sole centre after it.
//!
//! Robot stance timeline (a small fixed-capacity queue of planned robot stance changes):
//! * in direct mode (no prediction), a human lift observed at `T` is planned for the robot at
//!   `T + preview_s`: the preview controller then sees the whole ZMP step in its window, and
//!   the delay equals the preview length;
//! * in predict mode, a predicted DS→SS change at `t_s` within the preview horizon is
//!   planned at `t_s - predicted_lift_anticipation_s` as soon as it enters the horizon, so the
//!   ZMP is over the new support foot when the human lifts and the robot's foot leaves the
//!   ground with the human's; the prediction is followed while it moves and dropped if it
//!   vanishes (before the ZMP has started to move); a predicted lift goes ahead on its time
//!   without waiting for the human (the human's lift then confirms it); the robot's touchdown
//!   is planned from the predicted human touchdown, `predicted_touchdown_lead_s` earlier but
//!   at least `min_single_support_s` after its lift, and fixed when the human lands; while the
//!   robot stands on one foot a lift is planned only after its touchdown, and a double support
//!   before a lift lasts at least `zmp_lead_s + min_phase_s`, so the ZMP reference never steps
//!   onto a foot in the air (human double supports in CMU walks last 40-120 ms); a predicted
//!   single support on the other foot right after the human's current one is a lift too (the
//!   human estimate can miss a 40 ms double support);
//! * an observed human lift no prediction announced is followed `unpredicted_lift_delay_s`
//!   later (default 0.9 s, inside the preview window, so the ZMP step is still previewed); a
//!   robot that so fell behind gets back in step when the prediction has a lift with the same
//!   support foot at most `resync_max_wait_s` after its delayed one: it makes that lift
//!   instead and skips the steps in between (one gait cycle);
//! * observed human single supports shorter than `min_human_phase_s` are flickers of the
//!   stance estimate and ignored (an observed lift counts from when it began), also in the
//!   predicted changes;
//! * the robot lifts at the planned time only once the human has lifted that foot (or the lift
//!   was predicted), no swing of the last step is still landing (`landing_pending`), the
//!   model's capture point `c + ċ/ω` is at least `lift_margin_m` inside the new support sole
//!   (`lift_capture_point`; otherwise its ZMP) and so is the robot's measured capture point
//!   (the caller's, by `lift_measured_capture_margin_m`); without prediction the
//!   human touchdown is replayed with the same delay, so single-support durations are kept
//!   (but never shorter than `min_single_support_s`: the stance estimate of a brisk first
//!   step can show a 0.1 s single support, less than a NAO foot needs to swing);
//! * the CoM height of the cart-table model is reset at every robot stance change from the
//!   current CoM target height above the support soles (gains are recomputed in place, without
//!   allocation, when it moved by more than `com_height_tolerance_m`), so squats work.
//!
//! Times are seconds on the caller's clock (monotone, one call per `dt_s`). Deterministic and
//! allocation-free per tick.

mod direct_phase;
mod human;

pub use human::HumanStanceFilter;
mod preview_phase;
mod stepping;

use super::lipm::{CartState, CartTable};
use super::preview::{Axis, PreviewController, PreviewError, PreviewParams, ZmpRefRing};
use super::support::{SoleGeometry, SupportError, SupportPolygon};
use super::{single_support, support_foot, Foot, Stance};
use crate::spatial::{Iso3, Vec2, Vec3};

/// Capacity of the planned robot stance-change queue.
pub const PLAN_CAPACITY: usize = 32;
const EPS_S: f64 = 1e-9;

/// Planner parameters.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerParams {
    /// The ZMP reference steps to the new support sole this long before the planned lift (s).
    pub zmp_lead_s: f64,
    /// Natural frequency of the critically damped CoM filter in direct phases (Hz).
    pub direct_bandwidth_hz: f64,
    /// The robot lifts only when the model ZMP (with `lift_capture_point`: the model's
    /// capture point) is at least this far inside the new sole (m).
    pub lift_margin_m: f64,
    /// A predicted lift the human has not made is dropped this long after its time (s).
    pub ready_timeout_s: f64,
    /// Minimum duration of any planned robot stance phase (s). A double support before a
    /// lift lasts at least `zmp_lead_s + min_phase_s`, so the ZMP reference never steps to a
    /// foot that has not landed.
    pub min_phase_s: f64,
    /// Shortest robot single support (the swing foot's flight) (s). The robot lands with the
    /// (delayed or predicted) human, but never sooner than this after its own lift. Default
    /// 0.25 s. Why this default: `docs/tuning.md`, "Defaults".
    pub min_single_support_s: f64,
    /// Predict mode: a human lift no prediction announced is followed this long after it (the
    /// ZMP step still goes through the preview window), at most a preview length (s). Default
    /// 0.9 s. Why this default: `docs/tuning.md`, "Defaults".
    pub unpredicted_lift_delay_s: f64,
    /// Predict mode: a robot that fell behind the human (following an unpredicted lift late)
    /// replaces its delayed lift by a predicted lift with the same support foot that comes at
    /// most this much later, skipping the steps in between, and is in step again (s; 0 =
    /// never). Default 0.4 s. Why this default: `docs/tuning.md`, "Defaults".
    pub resync_max_wait_s: f64,
    /// Resynchronise also onto the next predicted lift of the *other* support foot when it
    /// comes before the delayed lift or at most `resync_max_wait_s` after it: the robot skips
    /// one human step (and swings the same foot twice) instead of a gait cycle. Why this
    /// default: `docs/tuning.md`, "Defaults".
    pub resync_other_support: bool,
    /// A human single support (observed or predicted) lasting less than this is a flicker of
    /// the stance estimate and is ignored (no foot swings that fast; double supports of
    /// fast walks can be shorter and always count); an observed lift counts from when it
    /// began (s).
    pub min_human_phase_s: f64,
    /// Predict mode: the robot lands this long before the predicted human touchdown, so the ZMP
    /// can move to the next support foot although the human's double support is short (CMU
    /// walks: 40-120 ms) (s). Default 0.12 s. Why this default: `docs/tuning.md`, "Defaults".
    pub predicted_touchdown_lead_s: f64,
    /// Predict mode: the robot lifts this long before the predicted human lift, without waiting
    /// for the human (the position-controlled foot needs 30-40 ms to leave the ground) (s).
    /// Default 0.10 s. Why this default: `docs/tuning.md`, "Defaults".
    pub predicted_lift_anticipation_s: f64,
    /// Direct mode (no prediction): the double-support CoM/ZMP target is the human's delayed by
    /// the preview length, so the preview window holds the robot's true future reference.
    /// Set false when predicted stance changes drive the plan (predict mode).
    pub delayed_reference: bool,
    /// In direct (double-support) phases the model ZMP is kept within the box of the two
    /// sole centres widened by this much (m): the CoM filter's acceleration is limited so.
    pub direct_zmp_extent_m: f64,
    /// Gains are recomputed at a stance change when `z_c` moved by more than this (m).
    pub com_height_tolerance_m: f64,
    /// Lowest and highest cart-table CoM height accepted (m).
    pub com_height_range_m: [f64; 2],
    /// When the ZMP plan changes by more than this without having been previewed (an
    /// unannounced change), the preview controller restarts bumplessly from its state (m).
    pub replan_threshold_m: f64,
    /// The single-support ZMP reference lies this far from the sole centre towards the other
    /// foot, along the sole's lateral axis (m; 0 = the source paper's sole centre). A smaller
    /// lateral CoM sway asks less of the hip and ankle roll servos. Default 0.01 m. Why this
    /// default: `docs/tuning.md`, "Defaults".
    pub single_support_zmp_inward_m: f64,
    /// The single-support ZMP reference lies this far ahead of the sole centre (m).
    pub single_support_zmp_forward_m: f64,
    /// The double-support CoM/ZMP target stays at least this far inside each sole centre along
    /// the segment between them (m; 0 = the source paper's clamp to the nearer centre; the
    /// midpoint when the feet are closer than twice this). Default 0.025 m. Why this default:
    /// `docs/tuning.md`, "Defaults".
    pub double_support_inset_m: f64,
    /// The robot lifts only when the model's capture point `c + ċ/ω` (ω = √(g/z_c)), not only
    /// its ZMP, is at least `lift_margin_m` inside the new sole: a CoM that still moves towards
    /// the sole edge would carry the robot over it once it stands on one foot (the preview then
    /// asks for a ZMP beyond the edge: measured 8 cm outside on CMU 07_05 with the HMM lifting
    /// 0.08 s early). Default on. Why this default: `docs/tuning.md`, "Defaults".
    pub lift_capture_point: bool,
    /// The robot lifts only when its *measured* capture point (the caller's, from the measured
    /// CoM and its filtered velocity) is at least `lift_measured_capture_margin_m` inside the
    /// new sole: a real CoM that lags the model's and then swings past it (a short robot double
    /// support, the lateral transfer still under way) carries the robot over the sole's outer
    /// edge once it stands on one foot (measured on CMU 07_09 with the HMM lifting 0.1 s before
    /// the human: the CoM moved outwards at 0.35 m/s at the lift, the support sole rolled 15°
    /// and the robot fell). Default on. Why this default: `docs/tuning.md`, "Defaults".
    pub lift_measured_capture_point: bool,
    /// Margin of the measured capture-point condition (m; negative: outside the sole).
    /// Default 0.01 m: from standing without noise 0 and −0.01 m let 07_09 and 07_12 with
    /// the HMM fall, 0.015 m none, 0.02 m 07_12.
    pub lift_measured_capture_margin_m: f64,
    /// The robot lifts a foot only while the other one carries load (measured,
    /// [`PlannerInput::support_loaded`]). Default off: holding a lift while the plan's ZMP
    /// moves on made three of the 12 CMU 07 walks fall with the oracle (from standing); the
    /// demo's playhead jumps, for which it was made, are phase-matched at the source instead.
    pub lift_requires_loaded_support: bool,
    /// After a reference switch (live ↔ delayed) the robot lifts a foot no sooner than this
    /// (s): the new plan's first lift was not in the preview window before the switch, so the
    /// CoM must cross to the support foot in this time (a lateral transfer of 4-5 cm at
    /// ω = √(g/z_c) ≈ 6.1 rad/s takes about 0.25 s). Default 0 (off: with 0.15-0.3 s the
    /// demo's scripted drive falls; open). Why: `docs/tuning.md`,
    /// "`PlannerParams::switch_lift_notice_s`". Last, so that recorded sessions from before
    /// it still decode (records store the parameters by position).
    pub switch_lift_notice_s: f64,
    /// After a reference switch (live ↔ delayed) the robot's first lift waits until the
    /// model CoM is at most this far outside the new support sole (m; negative: inside it;
    /// a large value turns the condition off). The new plan's first lift was not previewed
    /// before the switch, and the capture point can already be inside the sole while the
    /// CoM still stands between the feet: lifting then set a live stream's robot rocking
    /// until it fell. Why this default: `docs/tuning.md`,
    /// "`PlannerParams::switch_lift_com_outside_m`". After `switch_lift_notice_s`, for the
    /// same reason.
    pub switch_lift_com_outside_m: f64,
}

impl Default for PlannerParams {
    fn default() -> Self {
        Self {
            zmp_lead_s: 0.05,
            direct_bandwidth_hz: 1.0,
            lift_margin_m: 0.01,
            direct_zmp_extent_m: 0.01,
            delayed_reference: true,
            ready_timeout_s: 0.6,
            min_phase_s: 0.05,
            min_single_support_s: 0.25,
            unpredicted_lift_delay_s: 0.9,
            resync_max_wait_s: 0.4,
            resync_other_support: true,
            min_human_phase_s: 0.08,
            predicted_touchdown_lead_s: 0.12,
            predicted_lift_anticipation_s: 0.10,
            com_height_tolerance_m: 0.002,
            com_height_range_m: [0.1, 0.4],
            replan_threshold_m: 0.005,
            single_support_zmp_inward_m: 0.01,
            single_support_zmp_forward_m: 0.0,
            double_support_inset_m: 0.025,
            lift_capture_point: true,
            lift_measured_capture_point: true,
            lift_requires_loaded_support: false,
            lift_measured_capture_margin_m: 0.01,
            switch_lift_notice_s: 0.0,
            switch_lift_com_outside_m: 0.015,
        }
    }
}

/// A (predicted) human stance change: from `t_s` on the stance is `stance`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StanceChange {
    /// Time of the change (s).
    pub t_s: f64,
    /// Stance from then on.
    pub stance: Stance,
}

/// One tick of planner input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerInput<'a> {
    /// Time of this tick (s); must advance by `dt_s` per call.
    pub t_s: f64,
    /// The human's stance now.
    pub human_stance: Stance,
    /// CoM target from the motion mapping (world; z = desired CoM height).
    pub com_target_in_world: Vec3,
    /// Robot left foot (ankle frame) pose.
    pub world_from_left_foot: Iso3,
    /// Robot right foot (ankle frame) pose.
    pub world_from_right_foot: Iso3,
    /// Predicted future human stance changes, sorted by time; empty without prediction.
    pub predicted_changes: &'a [StanceChange],
    /// Where each foot (`[left, right]`, ankle frame) lands at the end of its current or
    /// next swing, when known (the footstep plan); `None`: where it is now. The reference
    /// window uses it for the phases after that swing, so a landing does not move the
    /// previewed ZMP (an unannounced step forces a replan whose CoM catch-up asks for more
    /// ankle torque than NAO has).
    pub footholds: [Option<Iso3>; 2],
    /// The swing foot of the last single support is still in the air (its timed swing has
    /// not landed): no new lift until it is down.
    pub landing_pending: bool,
    /// The robot's measured capture point `c + ċ/ω` (from its measured CoM), when known;
    /// with [`PlannerParams::lift_measured_capture_point`] a lift waits until it is inside
    /// the new sole.
    pub capture_point_measured_in_world: Option<Vec2>,
    /// Which robot feet the force sensors find carrying load (`[left, right]`), when known;
    /// with [`PlannerParams::lift_requires_loaded_support`] a lift waits until the new
    /// support foot carries load (a swing that "landed" above the ground, or a foot still
    /// rocking on an edge, supports nothing).
    pub support_loaded: Option<[bool; 2]>,
}

/// How the CoM is produced this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum PlannerPhase {
    /// CoM follows the DS target through the third-order filter.
    Direct,
    /// CoM from the preview controller over the planned ZMP reference.
    Preview,
}

/// A robot foot lift executed this tick.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct LiftEvent {
    /// Support foot of the new single support.
    pub support: Foot,
    /// When the human lifted the foot (s).
    pub human_t_s: f64,
    /// When the robot lifts it (this tick) (s).
    pub robot_t_s: f64,
    /// `robot_t_s - human_t_s` (s).
    pub delay_s: f64,
    /// Whether the lift was planned from a prediction.
    pub predicted: bool,
}

/// One tick of planner output.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerOutput {
    /// Time of the tick (s).
    pub t_s: f64,
    /// Direct or preview.
    pub phase: PlannerPhase,
    /// The robot's stance: in `LS` it may lift the right foot, in `RS` the left.
    pub robot_stance: Stance,
    /// ZMP reference of this tick (world XY).
    pub zmp_ref_in_world: Vec2,
    /// Cart-table ZMP of the desired CoM, `c - (z_c/g) c''` (world XY); use as `p_d`.
    pub zmp_in_world: Vec2,
    /// Desired CoM (world).
    pub com_in_world: Vec3,
    /// Desired CoM velocity (m/s).
    pub com_vel_m_s: Vec3,
    /// Desired CoM acceleration (m/s²).
    pub com_acc_m_s2: Vec3,
    /// Cart-table CoM height in use (m).
    pub model_com_height_m: f64,
    /// Signed distance of `zmp_in_world` to the robot's support polygon (m, positive inside).
    pub zmp_margin_m: f64,
    /// Next planned robot lift: (time, support foot).
    pub next_lift: Option<(f64, Foot)>,
    /// In single support: the planned touchdown ending it (s), once the human has landed.
    pub next_touchdown_s: Option<f64>,
    /// Set on the tick the robot lifts a foot.
    pub lift: Option<LiftEvent>,
    /// Whether the preview gains were recomputed this tick (CoM height reset).
    pub gains_recomputed: bool,
}

/// Planner errors.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum PlannerError {
    /// Preview controller failure.
    #[error("planner: {0}")]
    Preview(#[from] PreviewError),
    /// Support geometry failure.
    #[error("planner: {0}")]
    Support(#[from] SupportError),
    /// A parameter is out of range.
    #[error("planner parameter {name} = {value} is out of range")]
    InvalidParameter {
        /// Name.
        name: &'static str,
        /// Value.
        value: f64,
    },
    /// A non-finite input.
    #[error("planner input {name} is not finite at t = {t_s} s")]
    NonFiniteInput {
        /// Field name.
        name: &'static str,
        /// Tick time.
        t_s: f64,
    },
    /// Too many planned stance changes.
    #[error("planner queue full ({PLAN_CAPACITY} planned stance changes) at t = {t_s} s")]
    QueueFull {
        /// Tick time.
        t_s: f64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
struct Planned {
    t_s: f64,
    stance: Stance,
    predicted: bool,
    /// Time of the corresponding human change, once observed.
    human_t_s: Option<f64>,
}

const EMPTY: Planned = Planned {
    t_s: 0.0,
    stance: Stance::DS,
    predicted: false,
    human_t_s: None,
};

#[derive(Debug, Clone, Copy, PartialEq)]
struct Queue {
    items: [Planned; PLAN_CAPACITY],
    len: usize,
}

impl Queue {
    fn as_slice(&self) -> &[Planned] {
        &self.items[..self.len]
    }
    fn as_mut_slice(&mut self) -> &mut [Planned] {
        &mut self.items[..self.len]
    }
    fn push(&mut self, p: Planned) -> bool {
        if self.len >= PLAN_CAPACITY {
            return false;
        }
        self.items[self.len] = p;
        self.len += 1;
        true
    }
    fn insert(&mut self, at: usize, p: Planned) -> bool {
        if self.len >= PLAN_CAPACITY || at > self.len {
            return false;
        }
        self.items.copy_within(at..self.len, at + 1);
        self.items[at] = p;
        self.len += 1;
        true
    }
    fn pop_front(&mut self) {
        if self.len > 0 {
            self.items.copy_within(1..self.len, 0);
            self.len -= 1;
        }
    }
    fn truncate(&mut self, len: usize) {
        self.len = self.len.min(len);
    }
}

/// Stance-phase ZMP/CoM planner. Build once per parameter set, call
/// [`StancePlanner::update`] once per tick.
#[derive(Debug, Clone)]
pub struct StancePlanner {
    params: PlannerParams,
    sole: SoleGeometry,
    preview: PreviewController,
    ring: ZmpRefRing,
    /// Past double-support targets, newest at `history_head` (delayed reference, direct mode).
    history: Vec<Vec2>,
    history_head: usize,
    phase: PlannerPhase,
    /// CoM state per axis in direct phases (x, y) and the CoM height filter (always).
    direct: [CartState; 2],
    com_z: CartState,
    robot_stance: Stance,
    /// The human's stance as accepted (`min_human_phase_s`).
    human: HumanStanceFilter,
    queue: Queue,
    /// Delay of the step the robot is in (robot lift - human lift).
    current_delay_s: f64,
    /// When the robot made its last lift (s).
    last_lift_t_s: f64,
    /// The robot's current single support began on a prediction the human has not yet
    /// confirmed by lifting.
    step_unconfirmed: bool,
    /// After a resynchronisation (see [`PlannerParams::resync_max_wait_s`]): human lifts that
    /// began before this time belong to the skipped gait cycle and are ignored (s).
    resync_skip_until_s: f64,
    /// When the robot last came down into double support (s).
    last_touchdown_t_s: f64,
    /// Time of the last reference switch (the first lift of the new plan waits
    /// `switch_lift_notice_s` after it).
    switched_at_t_s: f64,
    /// Support foot of the last robot single support, until the CoM returns to direct control.
    last_support: Option<Foot>,
    started: bool,
    /// A switch between the delayed and the live reference asked for and not yet made.
    requested_delayed: Option<bool>,
}

/// What a tick knows of the feet and the double-support target
/// ([`StancePlanner::begin_tick`]).
#[derive(Debug, Clone, Copy)]
struct Footing {
    /// Sole centres `[left, right]` (world XY, m).
    centre: [Vec2; 2],
    /// The double-support target of the live CoM target (world XY, m).
    ds_live: Vec2,
    /// The double-support target the robot follows now: the live one, or on the delayed
    /// reference the one of a preview length ago (world XY, m).
    ds_target: Vec2,
    /// Sole heights `[left, right]` (world z, m).
    ground: [f64; 2],
    /// Whether the plan runs on the delayed reference this tick.
    delayed: bool,
}

/// The CoM of a tick's phase.
#[derive(Debug, Clone, Copy)]
struct PhaseCom {
    /// CoM state per axis (x, y).
    com: [CartState; 2],
    /// The model's ZMP (world XY, m).
    zmp_xy: Vec2,
    /// The ZMP reference now (world XY, m).
    zmp_ref_in_world: Vec2,
    /// Whether the preview gains were recomputed (a new cart-table height).
    gains_recomputed: bool,
}

fn third_order_jerk(s: &CartState, target: f64, w: f64) -> f64 {
    w * w * w * (target - s.pos_m) - 3.0 * w * w * s.vel_m_s - 3.0 * w * s.acc_m_s2
}

impl StancePlanner {
    /// Asks for the reference delayed by the preview length (`true`: direct mode, no
    /// prediction) or the live one (`false`: predicted stance changes drive the plan). The
    /// switch is made at the robot's next double support with no landing pending: the planned
    /// stance changes of the old reference are dropped (the robot stands until the new
    /// reference plans its next step: a delay, never a lift the new plan did not make) and the
    /// delayed history restarts from the current double-support target, so the reference
    /// does not jump to where the human was a preview length ago.
    pub fn request_delayed_reference(&mut self, delayed: bool) {
        self.requested_delayed = (delayed != self.params.delayed_reference).then_some(delayed);
    }

    /// Whether the plan runs on the delayed reference now.
    pub fn delayed_reference(&self) -> bool {
        self.params.delayed_reference
    }

    /// Whether a reference switch is waiting for the robot's next double support.
    pub fn reference_switch_pending(&self) -> bool {
        self.requested_delayed.is_some()
    }

    /// Makes an asked-for reference switch when the robot stands on both feet.
    fn switch_reference_if_due(&mut self, landing_pending: bool, t_s: f64) {
        let Some(delayed) = self.requested_delayed else {
            return;
        };
        if self.robot_stance != Stance::DS || landing_pending {
            return;
        }
        self.params.delayed_reference = delayed;
        self.requested_delayed = None;
        self.switched_at_t_s = t_s;
        self.queue.truncate(0);
        self.step_unconfirmed = false;
        let newest = self.history.get(self.history_head).copied();
        if let Some(v) = newest {
            self.history.iter_mut().for_each(|h| *h = v);
        }
    }

    /// Builds the planner (computes the preview gains).
    ///
    /// # Errors
    /// [`PlannerError`] for bad parameters.
    pub fn new(
        preview: &PreviewParams,
        params: &PlannerParams,
        sole: &SoleGeometry,
    ) -> Result<Self, PlannerError> {
        sole.validate().map_err(SupportError::from)?;
        let dt = preview.dt_s;
        let nyquist = 0.5 / dt;
        let checks = [
            ("zmp_lead_s", params.zmp_lead_s, params.zmp_lead_s >= 0.0),
            (
                "direct_bandwidth_hz",
                params.direct_bandwidth_hz,
                params.direct_bandwidth_hz > 0.0 && params.direct_bandwidth_hz < 0.1 * nyquist,
            ),
            ("lift_margin_m", params.lift_margin_m, true),
            (
                "ready_timeout_s",
                params.ready_timeout_s,
                params.ready_timeout_s >= 0.0,
            ),
            ("min_phase_s", params.min_phase_s, params.min_phase_s >= 0.0),
            (
                "switch_lift_notice_s",
                params.switch_lift_notice_s,
                params.switch_lift_notice_s >= 0.0,
            ),
            (
                "switch_lift_com_outside_m",
                params.switch_lift_com_outside_m,
                !params.switch_lift_com_outside_m.is_nan(),
            ),
            (
                "min_single_support_s",
                params.min_single_support_s,
                params.min_single_support_s >= 0.0,
            ),
            (
                "unpredicted_lift_delay_s",
                params.unpredicted_lift_delay_s,
                params.unpredicted_lift_delay_s >= 0.0,
            ),
            (
                "resync_max_wait_s",
                params.resync_max_wait_s,
                params.resync_max_wait_s >= 0.0,
            ),
            (
                "min_human_phase_s",
                params.min_human_phase_s,
                params.min_human_phase_s >= 0.0,
            ),
            (
                "predicted_touchdown_lead_s",
                params.predicted_touchdown_lead_s,
                params.predicted_touchdown_lead_s >= 0.0,
            ),
            (
                "predicted_lift_anticipation_s",
                params.predicted_lift_anticipation_s,
                params.predicted_lift_anticipation_s >= 0.0,
            ),
            (
                "com_height_tolerance_m",
                params.com_height_tolerance_m,
                params.com_height_tolerance_m >= 0.0,
            ),
            (
                "replan_threshold_m",
                params.replan_threshold_m,
                params.replan_threshold_m >= 0.0,
            ),
            (
                "single_support_zmp_inward_m",
                params.single_support_zmp_inward_m,
                params.single_support_zmp_inward_m.abs() < 0.5 * sole.width_m,
            ),
            (
                "single_support_zmp_forward_m",
                params.single_support_zmp_forward_m,
                params.single_support_zmp_forward_m.abs() < 0.5 * sole.length_m,
            ),
            (
                "double_support_inset_m",
                params.double_support_inset_m,
                (0.0..0.5 * sole.width_m).contains(&params.double_support_inset_m),
            ),
            (
                "lift_measured_capture_margin_m",
                params.lift_measured_capture_margin_m,
                params.lift_measured_capture_margin_m.abs() < 0.5 * sole.width_m,
            ),
            (
                "com_height_range_m",
                params.com_height_range_m[0],
                params.com_height_range_m[0] > 0.0
                    && params.com_height_range_m[1] > params.com_height_range_m[0],
            ),
        ];
        for (name, value, ok) in checks {
            if !(value.is_finite() && ok) {
                return Err(PlannerError::InvalidParameter { name, value });
            }
        }
        let preview = PreviewController::new(preview)?;
        let n = preview.n_preview();
        Ok(Self {
            params: *params,
            sole: *sole,
            ring: ZmpRefRing::new(n + 1, Vec2::zeros()),
            history: vec![Vec2::zeros(); n + 1],
            history_head: 0,
            preview,
            phase: PlannerPhase::Direct,
            direct: [CartState::default(); 2],
            com_z: CartState::default(),
            robot_stance: Stance::DS,
            human: HumanStanceFilter::default(),
            queue: Queue {
                items: [EMPTY; PLAN_CAPACITY],
                len: 0,
            },
            current_delay_s: 0.0,
            last_lift_t_s: 0.0,
            step_unconfirmed: false,
            resync_skip_until_s: f64::NEG_INFINITY,
            last_touchdown_t_s: f64::NEG_INFINITY,
            switched_at_t_s: f64::NEG_INFINITY,
            last_support: None,
            started: false,
            requested_delayed: None,
        })
    }

    /// Planner parameters.
    pub fn params(&self) -> &PlannerParams {
        &self.params
    }

    /// The preview controller (gains, model).
    pub fn preview(&self) -> &PreviewController {
        &self.preview
    }

    /// The ZMP reference window of the last preview tick.
    pub fn zmp_ref_window(&self) -> &ZmpRefRing {
        &self.ring
    }

    /// The robot's stance now.
    pub fn robot_stance(&self) -> Stance {
        self.robot_stance
    }

    fn preview_s(&self) -> f64 {
        self.preview.n_preview() as f64 * self.preview.params().dt_s
    }

    fn dt_s(&self) -> f64 {
        self.preview.params().dt_s
    }

    /// Time from which the ZMP reference shows a planned change.
    fn switch_time(&self, p: &Planned) -> f64 {
        match p.stance {
            Stance::DS => p.t_s,
            _ => p.t_s - self.params.zmp_lead_s,
        }
    }

    fn push(&mut self, p: Planned, t_s: f64) -> Result<(), PlannerError> {
        if self.queue.push(p) {
            Ok(())
        } else {
            Err(PlannerError::QueueFull { t_s })
        }
    }

    /// Shortest time between a planned change to `prev` and the next one to `next`.
    fn min_gap_s(&self, prev: Stance, next: Stance) -> f64 {
        match (prev, next) {
            (Stance::DS, Stance::LS | Stance::RS) => {
                self.params.zmp_lead_s + self.params.min_phase_s
            }
            _ => self.params.min_phase_s,
        }
    }

    /// Earliest time for a first planned change to `next` (after the robot's own stance now).
    fn earliest_first(&self, t: f64, next: Stance) -> f64 {
        if self.robot_stance == Stance::DS && next != Stance::DS {
            t.max(self.last_touchdown_t_s + self.min_gap_s(Stance::DS, next))
                .max(self.switched_at_t_s + self.params.switch_lift_notice_s)
        } else {
            t
        }
    }

    /// Earliest time for a new last entry of stance `next`.
    fn earliest_next(&self, t: f64, next: Stance) -> f64 {
        match self.queue.as_slice().last() {
            Some(last) => last.t_s + self.min_gap_s(last.stance, next),
            None => self.earliest_first(t, next),
        }
    }

    /// Keeps the planned changes from `from` on at least their minimum gaps apart.
    fn respace_from(&mut self, from: usize) {
        if from == 0 {
            if let Some(&first) = self.queue.as_slice().first() {
                let floor = self.earliest_first(first.t_s, first.stance);
                if let Some(p) = self.queue.as_mut_slice().first_mut() {
                    p.t_s = floor;
                }
            }
        }
        for i in from.max(1)..self.queue.len {
            let (prev, cur) = (self.queue.items[i - 1], self.queue.items[i]);
            let floor = prev.t_s + self.min_gap_s(prev.stance, cur.stance);
            if let Some(p) = self.queue.items.get_mut(i) {
                p.t_s = p.t_s.max(floor);
            }
        }
    }

    /// Index of the last planned lift the robot has not made yet.
    fn pending_lift(&self) -> Option<usize> {
        self.queue
            .as_slice()
            .iter()
            .rposition(|p| p.stance != Stance::DS)
    }

    fn current_com(&self) -> [CartState; 2] {
        match self.phase {
            PlannerPhase::Direct => self.direct,
            PlannerPhase::Preview => [
                self.preview.state(Axis::X).com,
                self.preview.state(Axis::Y).com,
            ],
        }
    }

    fn model(&self) -> &CartTable {
        self.preview.model()
    }

    /// The cart-table height for the CoM target height above the support soles, if it moved
    /// by more than the tolerance.
    fn new_com_height(&self, ground_z_m: f64) -> Option<f64> {
        let [lo, hi] = self.params.com_height_range_m;
        let z = (self.com_z.pos_m - ground_z_m).clamp(lo, hi);
        let current = self.preview.params().com_height_m;
        ((z - current).abs() > self.params.com_height_tolerance_m).then_some(z)
    }

    /// Starts the plan at rest at the robot's current CoM (instead of at the first target), so
    /// the first ticks move the robot smoothly from where it stands.
    pub fn start_at(&mut self, com_in_world: Vec3) {
        self.started = true;
        self.direct = [
            CartState::at_rest(com_in_world.x),
            CartState::at_rest(com_in_world.y),
        ];
        self.com_z = CartState::at_rest(com_in_world.z);
        self.phase = PlannerPhase::Direct;
        let xy = Vec2::new(com_in_world.x, com_in_world.y);
        self.history.iter_mut().for_each(|h| *h = xy);
    }

    /// One control tick.
    ///
    /// # Errors
    /// [`PlannerError`] for non-finite inputs, a full plan queue or a preview failure.
    pub fn update(&mut self, input: &PlannerInput<'_>) -> Result<PlannerOutput, PlannerError> {
        self.switch_reference_if_due(input.landing_pending, input.t_s);
        let footing = self.begin_tick(input)?;
        let t = input.t_s;
        // 1. Human stance changes.
        self.accept_human_stance(input.human_stance, t)?;
        // 2. Predictions.
        self.refresh_prediction(t, input.predicted_changes)?;
        // 3. Due robot stance changes.
        let (lift, new_height) = self.make_due_changes(input, &footing)?;
        // 4. Phase, reference window and CoM.
        let phase = if self.needs_preview(t) {
            self.preview_phase(input, &footing, new_height)?
        } else {
            self.direct_phase(&footing, new_height)?
        };
        self.output(input, lift, phase)
    }

    /// Checks the inputs, advances the double-support target history and the CoM height
    /// filter, and returns what the tick knows of the feet and the double-support target.
    fn begin_tick(&mut self, input: &PlannerInput<'_>) -> Result<Footing, PlannerError> {
        let t = input.t_s;
        let target = input.com_target_in_world;
        if !t.is_finite() {
            return Err(PlannerError::NonFiniteInput {
                name: "t_s",
                t_s: t,
            });
        }
        if !(target.x.is_finite() && target.y.is_finite() && target.z.is_finite()) {
            return Err(PlannerError::NonFiniteInput {
                name: "com_target_in_world",
                t_s: t,
            });
        }
        let (wl, wr) = (&input.world_from_left_foot, &input.world_from_right_foot);
        let centre_l = self.sole.centre_in_world(Foot::Left, wl);
        let centre_r = self.sole.centre_in_world(Foot::Right, wr);
        if !(centre_l
            .iter()
            .chain(centre_r.iter())
            .all(|v| v.is_finite()))
        {
            return Err(PlannerError::NonFiniteInput {
                name: "world_from_foot",
                t_s: t,
            });
        }
        let ds_live = project_on_segment_inset(
            Vec2::new(target.x, target.y),
            centre_l,
            centre_r,
            self.params.double_support_inset_m,
        );
        let hist_len = self.history.len().max(1);
        if !self.started {
            self.history.iter_mut().for_each(|h| *h = ds_live);
        }
        self.history_head = (self.history_head + 1) % hist_len;
        if let Some(h) = self.history.get_mut(self.history_head) {
            *h = ds_live;
        }
        let delayed = self.params.delayed_reference;
        // With the delayed reference (direct mode) the robot runs `preview_s` behind the human:
        // its DS target now is the oldest sample, and the whole preview window is known.
        let ds_target = if delayed {
            self.history
                .get((self.history_head + 1) % hist_len)
                .copied()
                .unwrap_or(ds_live)
        } else {
            ds_live
        };
        let sole_z =
            |w: &Iso3, f: Foot| (w * nalgebra::Point3::from(self.sole.centre_in_foot(f))).z;
        let ground = [sole_z(wl, Foot::Left), sole_z(wr, Foot::Right)];
        let w_direct = self.direct_bandwidth_rad_s();

        if !self.started {
            self.started = true;
            self.direct = [
                CartState::at_rest(ds_target.x),
                CartState::at_rest(ds_target.y),
            ];
            self.com_z = CartState::at_rest(target.z);
            self.phase = PlannerPhase::Direct;
        } else {
            let j = third_order_jerk(&self.com_z, target.z, w_direct);
            self.com_z = self.model().step(&self.com_z, j);
        }

        Ok(Footing {
            centre: [centre_l, centre_r],
            ds_live,
            ds_target,
            ground,
            delayed,
        })
    }

    /// The direct filter's bandwidth (rad/s).
    fn direct_bandwidth_rad_s(&self) -> f64 {
        2.0 * std::f64::consts::PI * self.params.direct_bandwidth_hz
    }

    /// Whether the CoM goes through the preview controller this tick: the robot stands on one
    /// foot, or a lift is planned within the preview window.
    fn needs_preview(&self, t: f64) -> bool {
        let horizon = t + self.preview_s();
        self.robot_stance != Stance::DS
            || self
                .queue
                .as_slice()
                .iter()
                .any(|p| p.stance != Stance::DS && self.switch_time(p) <= horizon + EPS_S)
    }

    /// The tick's output from its lift and its phase's CoM.
    fn output(
        &self,
        input: &PlannerInput<'_>,
        lift: Option<LiftEvent>,
        phase: PhaseCom,
    ) -> Result<PlannerOutput, PlannerError> {
        let (wl, wr) = (&input.world_from_left_foot, &input.world_from_right_foot);
        let PhaseCom {
            com,
            zmp_xy,
            zmp_ref_in_world,
            gains_recomputed,
        } = phase;
        let polygon = SupportPolygon::of_stance(self.robot_stance, &self.sole, wl, wr)?;
        let next_lift = self
            .queue
            .as_slice()
            .iter()
            .find_map(|p| support_foot(p.stance).map(|f| (p.t_s, f)));
        let next_touchdown_s = if self.robot_stance == Stance::DS {
            None
        } else {
            self.queue
                .as_slice()
                .iter()
                .find(|p| p.stance == Stance::DS)
                .map(|p| p.t_s)
        };
        Ok(PlannerOutput {
            t_s: input.t_s,
            phase: self.phase,
            robot_stance: self.robot_stance,
            zmp_ref_in_world,
            zmp_in_world: zmp_xy,
            com_in_world: Vec3::new(com[0].pos_m, com[1].pos_m, self.com_z.pos_m),
            com_vel_m_s: Vec3::new(com[0].vel_m_s, com[1].vel_m_s, self.com_z.vel_m_s),
            com_acc_m_s2: Vec3::new(com[0].acc_m_s2, com[1].acc_m_s2, self.com_z.acc_m_s2),
            model_com_height_m: self.preview.params().com_height_m,
            zmp_margin_m: polygon.signed_distance_m(zmp_xy),
            next_lift,
            next_touchdown_s,
            lift,
            gains_recomputed,
        })
    }
}

/// `p` projected onto the segment `a`-`b`, clamped to its ends.
pub fn project_on_segment(p: Vec2, a: Vec2, b: Vec2) -> Vec2 {
    project_on_segment_inset(p, a, b, 0.0)
}

/// `p` projected onto the segment `a`-`b`, clamped to stay `inset_m` inside both ends (the
/// midpoint when the segment is shorter than `2 inset_m`).
pub fn project_on_segment_inset(p: Vec2, a: Vec2, b: Vec2, inset_m: f64) -> Vec2 {
    let d = b - a;
    let len2 = d.norm_squared();
    if len2 <= 0.0 {
        return a;
    }
    let len = len2.sqrt();
    let lo = (inset_m.max(0.0) / len).min(0.5);
    let s = ((p - a).dot(&d) / len2).clamp(lo, 1.0 - lo);
    a + d * s
}

#[cfg(test)]
mod tests {
    use super::*;

    const DT: f64 = 0.01;

    fn feet() -> (Iso3, Iso3) {
        (
            Iso3::translation(0.0, 0.05, 0.045_11),
            Iso3::translation(0.0, -0.05, 0.045_11),
        )
    }

    fn planner() -> StancePlanner {
        planner_with(PlannerParams::default())
    }

    fn planner_with(params: PlannerParams) -> StancePlanner {
        StancePlanner::new(&PreviewParams::default(), &params, &SoleGeometry::default()).unwrap()
    }

    /// The timeline's changes as a prediction (an oracle).
    fn oracle(timeline: &[(f64, Stance)]) -> Vec<StanceChange> {
        timeline
            .iter()
            .map(|&(t_s, stance)| StanceChange { t_s, stance })
            .collect()
    }

    /// Human stance timeline as (start time, stance) breakpoints.
    fn stance_at(timeline: &[(f64, Stance)], t: f64) -> Stance {
        timeline
            .iter()
            .rev()
            .find(|(ts, _)| *ts <= t + 1e-9)
            .map_or(Stance::DS, |(_, s)| *s)
    }

    struct Run {
        out: Vec<PlannerOutput>,
    }

    /// Runs `p` for `duration_s` with the human on `timeline`; with `predict` the prediction
    /// is the timeline itself (an oracle).
    fn run(
        p: &mut StancePlanner,
        timeline: &[(f64, Stance)],
        duration_s: f64,
        predict: bool,
        com_target: &dyn Fn(f64) -> Vec3,
    ) -> Run {
        let changes: Vec<StanceChange> = timeline
            .iter()
            .map(|&(t_s, stance)| StanceChange { t_s, stance })
            .collect();
        let predicted: &[StanceChange] = if predict { &changes } else { &[] };
        run_predicted(p, timeline, duration_s, predicted, com_target)
    }

    /// As [`run`] with a given fixed prediction.
    fn run_predicted(
        p: &mut StancePlanner,
        timeline: &[(f64, Stance)],
        duration_s: f64,
        predicted: &[StanceChange],
        com_target: &dyn Fn(f64) -> Vec3,
    ) -> Run {
        run_measured(p, timeline, duration_s, predicted, com_target, &|_| None)
    }

    /// As [`run_predicted`] with the robot's measured capture point given per tick.
    fn run_measured(
        p: &mut StancePlanner,
        timeline: &[(f64, Stance)],
        duration_s: f64,
        predicted: &[StanceChange],
        com_target: &dyn Fn(f64) -> Vec3,
        capture_point: &dyn Fn(f64) -> Option<Vec2>,
    ) -> Run {
        let (l, r) = feet();
        let mut out = vec![];
        let n = (duration_s / DT).round() as usize;
        for k in 0..n {
            let t = k as f64 * DT;
            let input = PlannerInput {
                t_s: t,
                human_stance: stance_at(timeline, t),
                com_target_in_world: com_target(t),
                world_from_left_foot: l,
                world_from_right_foot: r,
                predicted_changes: predicted,
                footholds: [None; 2],
                landing_pending: false,
                capture_point_measured_in_world: capture_point(t),
                support_loaded: None,
            };
            out.push(p.update(&input).unwrap());
        }
        Run { out }
    }

    /// The planner's input at `t` of a walk on the test feet: the human on `timeline`, the
    /// pelvis between the feet, nothing measured.
    fn walk_input<'a>(
        t: f64,
        timeline: &[(f64, Stance)],
        predicted: &'a [StanceChange],
    ) -> PlannerInput<'a> {
        let (l, r) = feet();
        PlannerInput {
            t_s: t,
            human_stance: stance_at(timeline, t),
            com_target_in_world: pelvis_mid(t),
            world_from_left_foot: l,
            world_from_right_foot: r,
            predicted_changes: predicted,
            footholds: [None; 2],
            landing_pending: false,
            capture_point_measured_in_world: None,
            support_loaded: None,
        }
    }

    /// A switch between the delayed and the live reference asked for while the robot stands
    /// on one foot waits for its next double support; asking for the reference in force
    /// changes nothing.
    #[test]
    fn a_reference_switch_waits_for_the_robots_double_support() {
        let mut p = planner();
        assert!(p.delayed_reference());
        p.request_delayed_reference(true);
        assert!(!p.reference_switch_pending());
        let timeline = walk(4, 0.4, 1.0);
        let mut requested_at = None;
        let mut switched = None;
        for k in 0..800 {
            let t = k as f64 * DT;
            let before = p.robot_stance();
            if requested_at.is_none() && before != Stance::DS {
                p.request_delayed_reference(false);
                assert!(p.reference_switch_pending());
                requested_at = Some(t);
            }
            p.update(&walk_input(t, &timeline, &[])).unwrap();
            if switched.is_none() && !p.delayed_reference() {
                switched = Some((t, before));
            }
        }
        let asked = requested_at.expect("the delayed robot made a step");
        let (t, stance) = switched.expect("the switch was made");
        assert!(t > asked, "switched at {t} s, asked at {asked} s");
        assert_eq!(stance, Stance::DS, "switched in {stance:?}");
        assert!(!p.reference_switch_pending());
    }

    /// A switch from the delayed to the live reference just before a predicted human lift
    /// (the predictions come back, as when a primitive is recognised again): the new plan's
    /// lift was not previewed, and without a condition the robot lifts its foot with the
    /// human, its weight still between the feet. By default the first lift after the switch
    /// waits for the model CoM to be within `switch_lift_com_outside_m` of the new support
    /// sole; with `switch_lift_notice_s` it also waits that long. (Live predict-mode runs on
    /// the simulated NAO fell sideways after such a lift, 35-40 ms after the switch, the CoM
    /// 2.6 cm from the sole: 3 of 9 runs.)
    #[test]
    fn the_first_lift_after_a_reference_switch_waits_for_the_weight_to_cross() {
        // (time from the switch to the lift, the CoM's signed distance to the support sole).
        let first_lift_after_switch = |notice_s: f64, com_outside_m: f64| {
            // Only the model ZMP holds the lift otherwise (the capture point's condition
            // lets a CoM moving fast towards the sole go, as in the live runs).
            let mut p = planner_with(PlannerParams {
                switch_lift_notice_s: notice_s,
                switch_lift_com_outside_m: com_outside_m,
                lift_capture_point: false,
                ..PlannerParams::default()
            });
            // A step every 0.6 s: the robot, a preview length (1.2 s) behind, has just
            // stood on its left foot when the human lifts onto the right one (2.8 s).
            let timeline = walk(4, 0.4, 0.6);
            let predicted = oracle(&timeline);
            let (wl, wr) = feet();
            let sole = SoleGeometry::default();
            let mut switched_at = None;
            for k in 0..400 {
                let t = k as f64 * DT;
                // 50 ms before the human's lift; the delayed robot stands.
                if (t - 2.75).abs() < 0.5 * DT {
                    assert_eq!(p.robot_stance(), Stance::DS);
                    p.request_delayed_reference(false);
                }
                let predicted_now: &[StanceChange] = if switched_at.is_some() || t > 2.75 {
                    &predicted
                } else {
                    &[]
                };
                let out = p.update(&walk_input(t, &timeline, predicted_now)).unwrap();
                if switched_at.is_none() && !p.delayed_reference() {
                    switched_at = Some(t);
                }
                if let (Some(t0), Some(lift)) = (switched_at, out.lift) {
                    let w = match lift.support {
                        Foot::Left => &wl,
                        Foot::Right => &wr,
                    };
                    let poly =
                        SupportPolygon::hull(&sole.corners_in_world(lift.support, w)).unwrap();
                    let c = out.com_in_world;
                    return (t - t0, poly.signed_distance_m(Vec2::new(c.x, c.y)));
                }
            }
            panic!("no lift after the switch at {switched_at:?}");
        };
        // Without a condition: 30 ms after the switch, the CoM still outside the sole.
        let (at_once, com_then) = first_lift_after_switch(0.0, 1.0);
        assert!(at_once < 0.05, "without a condition: {at_once} s");
        assert!(com_then < 0.0, "the CoM was {com_then} m inside the sole");
        // Asked for the CoM 1 cm inside the sole (the test feet's soles nearly meet in the
        // middle; the default, 1.5 cm outside, holds a lift with the weight over the other
        // foot, as in the live runs): the lift waits for it.
        let (waited, com) = first_lift_after_switch(0.0, -0.01);
        assert!(
            waited > at_once + 0.03,
            "lifted {waited} s after the switch"
        );
        assert!(com >= 0.01 - 0.002, "the CoM was {com} m inside the sole");
        let (noticed, _) = first_lift_after_switch(0.3, 1.0);
        assert!(noticed >= 0.3 - 1e-9, "lifted {noticed} s after the switch");
    }

    /// A human walk from standing: `steps` single supports (left first) starting at 1 s,
    /// each `single_s` long, one every `period_s`, double support in between.
    fn walk(steps: usize, single_s: f64, period_s: f64) -> Vec<(f64, Stance)> {
        let mut timeline = vec![(0.0, Stance::DS)];
        let mut t = 1.0;
        for i in 0..steps {
            timeline.push((t, if i % 2 == 0 { Stance::LS } else { Stance::RS }));
            timeline.push((t + single_s, Stance::DS));
            t += period_s;
        }
        timeline
    }

    fn pelvis_mid(_t: f64) -> Vec3 {
        Vec3::new(0.01, 0.0, 0.26)
    }

    #[test]
    fn double_support_target_is_clamped_projection() {
        let a = Vec2::new(0.02, 0.05);
        let b = Vec2::new(0.02, -0.05);
        assert!(
            (project_on_segment(Vec2::new(0.3, 0.01), a, b) - Vec2::new(0.02, 0.01)).norm() < 1e-12
        );
        assert!((project_on_segment(Vec2::new(0.0, 0.2), a, b) - a).norm() < 1e-12);
        assert!((project_on_segment(Vec2::new(0.0, -0.2), a, b) - b).norm() < 1e-12);
        // Inset: 2.5 cm inside each end; inside the range the projection is unchanged; a
        // segment shorter than twice the inset gives its midpoint.
        let inset = |p: Vec2| project_on_segment_inset(p, a, b, 0.025);
        assert!((inset(Vec2::new(0.0, 0.2)) - Vec2::new(0.02, 0.025)).norm() < 1e-12);
        assert!((inset(Vec2::new(0.0, -0.2)) - Vec2::new(0.02, -0.025)).norm() < 1e-12);
        assert!((inset(Vec2::new(0.3, 0.01)) - Vec2::new(0.02, 0.01)).norm() < 1e-12);
        let short = project_on_segment_inset(Vec2::new(0.0, 0.2), a, b, 0.06);
        assert!((short - Vec2::new(0.02, 0.0)).norm() < 1e-12);
    }

    /// The double-support target of a human standing over one foot stays
    /// `double_support_inset_m` inside that sole centre (regression: with the source paper's clamp the
    /// whole weight went onto one sole in double support and CMU 07_02 with the HMM rocked
    /// from one sole edge to the other and fell).
    #[test]
    fn double_support_target_keeps_both_feet_loaded() {
        let (l, r) = feet();
        let sole = SoleGeometry::default();
        let centre_l = sole.centre_in_world(Foot::Left, &l);
        for (inset, expect_y) in [(0.0, centre_l.y), (0.025, centre_l.y - 0.025)] {
            let params = PlannerParams {
                double_support_inset_m: inset,
                ..PlannerParams::default()
            };
            let mut planner =
                StancePlanner::new(&PreviewParams::default(), &params, &sole).unwrap();
            // The human's pelvis far over the left foot, standing.
            let target = Vec3::new(centre_l.x, centre_l.y + 0.05, 0.26);
            let mut out = None;
            for k in 0..300 {
                out = Some(
                    planner
                        .update(&PlannerInput {
                            t_s: k as f64 * DT,
                            human_stance: Stance::DS,
                            com_target_in_world: target,
                            world_from_left_foot: l,
                            world_from_right_foot: r,
                            predicted_changes: &[],
                            footholds: [None, None],
                            landing_pending: false,
                            capture_point_measured_in_world: None,
                            support_loaded: None,
                        })
                        .unwrap(),
                );
            }
            let out = out.unwrap();
            assert!(
                (out.com_in_world.y - expect_y).abs() < 2e-3,
                "inset {inset}: CoM y {} (want {expect_y})",
                out.com_in_world.y
            );
        }
    }

    #[test]
    fn without_prediction_lift_is_delayed_by_preview_length() {
        let mut p = planner();
        let timeline = [(0.0, Stance::DS), (1.0, Stance::LS), (3.0, Stance::DS)];
        let r = run(&mut p, &timeline, 6.0, false, &pelvis_mid);
        let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
        assert_eq!(lifts.len(), 1, "{lifts:?}");
        let lift = lifts[0];
        assert_eq!(lift.support, Foot::Left);
        assert!(!lift.predicted);
        assert!((lift.delay_s - 1.2).abs() < 1e-6, "delay {}", lift.delay_s);
        // The robot stays in DS until then, stands on the left foot, and replays the
        // touchdown with the same delay (3.0 + 1.2).
        for o in &r.out {
            let expect = if o.t_s < 2.2 - 1e-6 || o.t_s >= 4.2 - 1e-6 {
                Stance::DS
            } else {
                Stance::LS
            };
            assert_eq!(o.robot_stance, expect, "t = {}", o.t_s);
            assert!(
                o.zmp_margin_m >= 0.005,
                "t = {}: margin {}",
                o.t_s,
                o.zmp_margin_m
            );
        }
        // At the lift the ZMP is over the left sole centre, moved towards the right foot by
        // the single-support inward offset (the feet face +x).
        let at_lift = r.out.iter().find(|o| o.lift.is_some()).unwrap();
        let inward = p.params().single_support_zmp_inward_m;
        let centre = SoleGeometry::default().centre_in_world(Foot::Left, &feet().0)
            + Vec2::new(0.0, -inward);
        assert!(
            (at_lift.zmp_in_world - centre).norm() < 0.005,
            "{}",
            at_lift.zmp_in_world
        );
        // The ZMP starts to move only after the human lifted (no prediction).
        let before = r.out.iter().find(|o| (o.t_s - 0.99).abs() < 1e-9).unwrap();
        assert_eq!(before.phase, PlannerPhase::Direct);
        assert!((before.zmp_in_world.y - 0.0).abs() < 1e-3);
        // Back in direct double support at the end, CoM at the DS target.
        let last = r.out.last().unwrap();
        assert_eq!(last.phase, PlannerPhase::Direct);
        assert!((last.com_in_world.y).abs() < 2e-3, "{}", last.com_in_world);
    }

    #[test]
    fn with_prediction_zmp_reaches_support_foot_before_the_lift() {
        let mut p = planner();
        let timeline = [
            (0.0, Stance::DS),
            (2.0, Stance::RS),
            (2.6, Stance::DS),
            (4.0, Stance::LS),
            (4.5, Stance::DS),
        ];
        let r = run(&mut p, &timeline, 6.0, true, &pelvis_mid);
        let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
        assert_eq!(lifts.len(), 2, "{lifts:?}");
        let (l, rt) = feet();
        let sole = SoleGeometry::default();
        for (lift, (t_h, foot, w)) in lifts
            .iter()
            .zip([(2.0, Foot::Right, rt), (4.0, Foot::Left, l)])
        {
            assert!(lift.predicted);
            assert_eq!(lift.support, foot);
            // The robot lifts `predicted_lift_anticipation_s` before the predicted human lift.
            let lead = PlannerParams::default().predicted_lift_anticipation_s;
            assert!((lift.delay_s + lead).abs() < 1e-6, "delay {}", lift.delay_s);
            assert!((lift.robot_t_s - (t_h - lead)).abs() < 1e-6, "{lift:?}");
            // One tick before the robot lifts, the model ZMP is already inside the new sole.
            let before = r
                .out
                .iter()
                .find(|o| (o.t_s - (t_h - lead - DT)).abs() < 1e-6)
                .unwrap();
            let poly = SupportPolygon::hull(&sole.corners_in_world(foot, &w)).unwrap();
            let m = poly.signed_distance_m(before.zmp_in_world);
            assert!(m > 0.02, "t {t_h}: margin in new sole {m}");
        }
        for o in &r.out {
            assert!(
                o.zmp_margin_m >= 0.005,
                "t = {}: margin {}",
                o.t_s,
                o.zmp_margin_m
            );
        }
        // The robot lands `predicted_touchdown_lead_s` before the predicted human touchdown.
        let land = 2.6 - PlannerParams::default().predicted_touchdown_lead_s;
        let td = r.out.iter().find(|o| (o.t_s - land).abs() < 1e-6).unwrap();
        assert_eq!(td.robot_stance, Stance::DS);
        let ss = r
            .out
            .iter()
            .find(|o| (o.t_s - (land - DT)).abs() < 1e-6)
            .unwrap();
        assert_eq!(ss.robot_stance, Stance::RS);
    }

    #[test]
    fn a_lift_waits_for_the_measured_capture_point_inside_the_new_sole() {
        let timeline = [(0.0, Stance::DS), (2.0, Stance::RS), (2.6, Stance::DS)];
        let changes = oracle(&timeline);
        let (_, right) = feet();
        let sole = SoleGeometry::default();
        let centre_r = sole.centre_in_world(Foot::Right, &right);
        // The measured capture point stays between the feet until 2.2 s, then it is over the
        // right sole.
        let release_s = 2.2;
        let cp = |t: f64| {
            Some(if t < release_s - 1e-9 {
                Vec2::new(centre_r.x, 0.0)
            } else {
                centre_r
            })
        };
        let mut p = planner();
        let r = run_measured(&mut p, &timeline, 3.0, &changes, &pelvis_mid, &cp);
        let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
        assert_eq!(lifts.len(), 1, "{lifts:?}");
        assert!(
            (lifts[0].robot_t_s - release_s).abs() < 1e-6,
            "lifted at {} (planned {})",
            lifts[0].robot_t_s,
            2.0 - PlannerParams::default().predicted_lift_anticipation_s
        );
        // Without the condition the same measured capture point does not hold the lift.
        let mut p = planner_with(PlannerParams {
            lift_measured_capture_point: false,
            ..PlannerParams::default()
        });
        let r = run_measured(&mut p, &timeline, 3.0, &changes, &pelvis_mid, &cp);
        let lift = r.out.iter().find_map(|o| o.lift).unwrap();
        assert!(lift.robot_t_s < 2.0, "{lift:?}");
    }

    #[test]
    fn a_predicted_lift_waits_for_the_model_capture_point_inside_the_new_sole() {
        // The oracle predicts the human lift at 2 s; the robot would lift at 1.9 s. Just
        // before, the model CoM is put over the new support sole (its ZMP there too: no
        // acceleration) but moving outwards at 0.4 m/s, as after a slipping prediction: its
        // capture point lies beyond the sole's outer edge.
        let timeline = [(0.0, Stance::DS), (2.0, Stance::RS), (2.5, Stance::DS)];
        let changes = oracle(&timeline);
        let sole = SoleGeometry::default();
        let (l, rt) = feet();
        let centre_r = sole.centre_in_world(Foot::Right, &rt);
        let planned_s = 2.0 - PlannerParams::default().predicted_lift_anticipation_s;
        let first_lift = |capture: bool| -> Option<LiftEvent> {
            let mut p = planner_with(PlannerParams {
                lift_capture_point: capture,
                ..PlannerParams::default()
            });
            for k in 0..250 {
                let t = k as f64 * DT;
                let o = p
                    .update(&PlannerInput {
                        t_s: t,
                        human_stance: stance_at(&timeline, t),
                        com_target_in_world: pelvis_mid(t),
                        world_from_left_foot: l,
                        world_from_right_foot: rt,
                        predicted_changes: &changes,
                        footholds: [None; 2],
                        landing_pending: false,
                        capture_point_measured_in_world: None,
                        support_loaded: None,
                    })
                    .unwrap();
                if o.lift.is_some() {
                    return o.lift;
                }
                if (t - (planned_s - DT)).abs() < 1e-6 {
                    assert_eq!(p.phase, PlannerPhase::Preview);
                    let mut y = p.preview.state(Axis::Y);
                    y.com = CartState {
                        pos_m: centre_r.y,
                        vel_m_s: -0.4,
                        acc_m_s2: 0.0,
                    };
                    p.preview.set_state(Axis::Y, y);
                    let mut x = p.preview.state(Axis::X);
                    x.com = CartState::at_rest(centre_r.x);
                    p.preview.set_state(Axis::X, x);
                }
            }
            None
        };
        // On the model ZMP alone the robot lifts on time.
        let on_zmp = first_lift(false).unwrap();
        assert!((on_zmp.robot_t_s - planned_s).abs() < 1e-6, "{on_zmp:?}");
        // With the capture-point condition it waits until the model CoM has been stopped.
        let on_cp = first_lift(true).unwrap();
        assert!(on_cp.robot_t_s > planned_s + 0.5 * DT, "{on_cp:?}");
    }

    #[test]
    fn walking_without_prediction_replays_every_step_with_the_preview_delay() {
        let mut p = planner();
        let timeline = walk(6, 0.4, 0.6);
        let r = run(&mut p, &timeline, 8.0, false, &pelvis_mid);
        let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
        assert_eq!(lifts.len(), 6, "{lifts:?}");
        for l in &lifts {
            assert!((l.delay_s - 1.2).abs() < 1e-6, "{l:?}");
        }
        for o in &r.out {
            assert!(
                o.zmp_margin_m >= 0.0,
                "t = {}: margin {}",
                o.t_s,
                o.zmp_margin_m
            );
        }
    }

    /// Regression (CMU 07_02 and 07_07 fell): a brisk first human step whose single support
    /// the stance estimate shows 0.1 s long was replayed as a 0.1 s robot single support;
    /// the swing foot landed 15-19 mm high and pitched, and the robot fell. Every robot
    /// single support now lasts at least `min_single_support_s`.
    #[test]
    fn a_short_human_single_support_gives_the_robot_its_shortest_swing() {
        let mut p = planner();
        let timeline = vec![
            (0.0, Stance::DS),
            (1.0, Stance::LS),
            (1.1, Stance::DS),
            (1.5, Stance::RS),
            (1.9, Stance::DS),
        ];
        let r = run(&mut p, &timeline, 5.0, false, &pelvis_mid);
        let mut ss_start = None;
        let mut durations = vec![];
        for o in &r.out {
            match (o.robot_stance, ss_start) {
                (Stance::DS, Some(t0)) => {
                    durations.push(o.t_s - t0);
                    ss_start = None;
                }
                (Stance::LS | Stance::RS, None) => ss_start = Some(o.t_s),
                _ => {}
            }
        }
        assert_eq!(durations.len(), 2, "{durations:?}");
        let min_ss = PlannerParams::default().min_single_support_s;
        assert!(durations[0] >= min_ss - 1e-9, "{durations:?}");
        // The normal 0.4 s step keeps its duration.
        assert!((durations[1] - 0.4).abs() < 0.011, "{durations:?}");
        for o in &r.out {
            assert!(o.zmp_margin_m >= 0.0, "t = {}: {}", o.t_s, o.zmp_margin_m);
        }
    }

    /// The robot lifts of a planner with `params` over `duration_s`, the human on `timeline`
    /// and the fixed prediction `predicted`.
    fn lifts_of(
        params: &PlannerParams,
        timeline: &[(f64, Stance)],
        predicted: &[StanceChange],
        duration_s: f64,
    ) -> Vec<LiftEvent> {
        let mut p = StancePlanner::new(&PreviewParams::default(), params, &SoleGeometry::default())
            .unwrap();
        run_predicted(&mut p, timeline, duration_s, predicted, &pelvis_mid)
            .out
            .iter()
            .filter_map(|o| o.lift)
            .collect()
    }

    /// In predict mode a human lift nothing predicted is followed
    /// `unpredicted_lift_delay_s` later (0.9 s), not a preview length.
    #[test]
    fn an_unannounced_lift_is_followed_the_unpredicted_delay_later() {
        let params = PlannerParams {
            delayed_reference: false,
            ..PlannerParams::default()
        };
        let timeline = vec![(0.0, Stance::DS), (1.0, Stance::LS), (1.4, Stance::DS)];
        // Prediction on, but it announces nothing.
        let lifts = lifts_of(&params, &timeline, &[], 4.0);
        assert_eq!(lifts.len(), 1, "{lifts:?}");
        let d = params.unpredicted_lift_delay_s;
        assert!((d - 0.9).abs() < 1e-12);
        assert!((lifts[0].delay_s - d).abs() < 0.011, "{lifts:?}");
        assert!(!lifts[0].predicted);
    }

    /// The lifts of an 8-step walk (0.4 s single support, a step every 0.55 s) whose
    /// prediction knows every change but the first lift, with prediction on and `params`.
    fn lifts_behind(params: PlannerParams) -> Vec<LiftEvent> {
        let params = PlannerParams {
            delayed_reference: false,
            ..params
        };
        let timeline = walk(8, 0.4, 0.55);
        let predicted: Vec<StanceChange> = timeline
            .iter()
            .skip(2)
            .map(|&(t_s, stance)| StanceChange { t_s, stance })
            .collect();
        lifts_of(&params, &timeline, &predicted, 6.0)
    }

    /// A first human step the prediction missed puts the robot `unpredicted_lift_delay_s`
    /// behind; the next predicted lift with the same support foot comes 0.15 s after that
    /// delayed lift, so the robot makes it instead and follows every later step on time.
    #[test]
    fn a_robot_behind_the_human_gets_back_in_step() {
        let lifts = lifts_behind(PlannerParams {
            resync_other_support: false,
            ..PlannerParams::default()
        });
        assert!(lifts.len() >= 5, "{lifts:?}");
        // No lift is the delayed one: the robot's first lift is the human's third, on time.
        assert!((lifts[0].human_t_s - 2.1).abs() < 1e-9, "{lifts:?}");
        for lift in &lifts {
            assert!(lift.predicted, "{lift:?}");
            assert!(lift.delay_s < 0.02, "{lift:?}");
        }
        // Without resynchronising the robot stays behind.
        let late = lifts_behind(PlannerParams {
            resync_max_wait_s: 0.0,
            resync_other_support: false,
            ..PlannerParams::default()
        });
        assert!(
            late.iter().filter(|l| l.delay_s > 0.5).count() >= 2,
            "{late:?}"
        );
    }

    #[test]
    fn a_robot_behind_can_get_back_in_step_on_the_other_foot() {
        let lifts = lifts_behind(PlannerParams {
            resync_other_support: true,
            ..PlannerParams::default()
        });
        assert!(lifts.len() >= 6, "{lifts:?}");
        // The robot skips only the unannounced first lift: its first is the human's second,
        // with the other support foot, on time.
        assert!((lifts[0].human_t_s - 1.55).abs() < 1e-9, "{lifts:?}");
        assert_eq!(lifts[0].support, Foot::Right, "{lifts:?}");
        for lift in &lifts {
            assert!(lift.predicted && lift.delay_s < 0.02, "{lift:?}");
        }
    }

    #[test]
    fn gain_change_mid_walk_is_bumpless() {
        // The CoM target is 4 cm above the initial model height: the first lift recomputes the
        // gains while the CoM is moving; the ZMP must stay inside the support polygon.
        let timeline = walk(6, 0.4, 0.6);
        for predict in [false, true] {
            let mut p = planner();
            let r = run(&mut p, &timeline, 8.0, predict, &|_| {
                Vec3::new(0.01, 0.0, 0.30)
            });
            let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
            assert_eq!(lifts.len(), 6, "predict {predict}: {lifts:?}");
            for l in &lifts {
                let lead = PlannerParams::default().predicted_lift_anticipation_s;
                let expect = if predict { -lead } else { 1.2 };
                assert!(
                    (l.delay_s - expect).abs() < 1e-6,
                    "predict {predict}: {l:?}"
                );
                assert_eq!(l.predicted, predict);
            }
            assert!(r.out.iter().any(|o| o.gains_recomputed) || predict);
            for o in &r.out {
                assert!(
                    o.zmp_margin_m >= 0.0,
                    "predict {predict} t = {}: margin {}",
                    o.t_s,
                    o.zmp_margin_m
                );
            }
        }
    }

    #[test]
    fn vanished_prediction_is_dropped_before_the_zmp_moves() {
        let mut p = planner();
        let (l, r) = feet();
        let wrong = [StanceChange {
            t_s: 1.5,
            stance: Stance::LS,
        }];
        let mut saw_plan = false;
        for k in 0..300 {
            let t = k as f64 * DT;
            let preds: &[StanceChange] = if t < 0.8 { &wrong } else { &[] };
            let o = p
                .update(&PlannerInput {
                    t_s: t,
                    human_stance: Stance::DS,
                    com_target_in_world: pelvis_mid(t),
                    world_from_left_foot: l,
                    world_from_right_foot: r,
                    predicted_changes: preds,
                    footholds: [None; 2],
                    landing_pending: false,
                    capture_point_measured_in_world: None,
                    support_loaded: None,
                })
                .unwrap();
            saw_plan |= o.next_lift.is_some();
            assert_eq!(o.robot_stance, Stance::DS);
            if t > 0.8 {
                assert!(o.next_lift.is_none(), "t {t}");
            }
            assert!(o.zmp_margin_m > 0.0);
        }
        assert!(saw_plan);
    }

    #[test]
    fn squat_changes_com_height_and_gains_at_stance_change() {
        let mut p = planner();
        let timeline = [(0.0, Stance::DS), (3.0, Stance::RS), (6.0, Stance::DS)];
        // Squat down by 4 cm between 0.5 and 2.5 s.
        let target = |t: f64| {
            let dz = -0.04 * ((t - 0.5) / 2.0).clamp(0.0, 1.0);
            Vec3::new(0.0, 0.0, 0.26 + dz)
        };
        let r = run(&mut p, &timeline, 7.0, true, &target);
        // The CoM follows the squat; the model height stays until the stance changes.
        // (The robot lifts `predicted_lift_anticipation_s` before the human's 3 s.)
        let before_s = 3.0 - PlannerParams::default().predicted_lift_anticipation_s - 0.05;
        let before = r
            .out
            .iter()
            .find(|o| (o.t_s - before_s).abs() < 1e-6)
            .unwrap();
        assert_eq!(before.robot_stance, Stance::DS);
        assert!(
            (before.com_in_world.z - 0.22).abs() < 5e-3,
            "{}",
            before.com_in_world
        );
        assert!((before.model_com_height_m - 0.26).abs() < 1e-12);
        let lift = r.out.iter().find(|o| o.lift.is_some()).unwrap();
        assert!(lift.gains_recomputed);
        assert!(
            (lift.model_com_height_m - 0.22).abs() < 3e-3,
            "{}",
            lift.model_com_height_m
        );
        for o in &r.out {
            assert!(
                o.zmp_margin_m >= 0.005,
                "t = {}: margin {}",
                o.t_s,
                o.zmp_margin_m
            );
        }
    }

    #[test]
    fn non_finite_input_is_an_error() {
        let mut p = planner();
        let (l, r) = feet();
        let err = p
            .update(&PlannerInput {
                t_s: 0.0,
                human_stance: Stance::DS,
                com_target_in_world: Vec3::new(f64::NAN, 0.0, 0.3),
                world_from_left_foot: l,
                world_from_right_foot: r,
                predicted_changes: &[],
                footholds: [None; 2],
                landing_pending: false,
                capture_point_measured_in_world: None,
                support_loaded: None,
            })
            .unwrap_err();
        assert!(matches!(err, PlannerError::NonFiniteInput { .. }));
    }

    #[test]
    fn planner_params_deny_unknown_fields() {
        let p: PlannerParams = toml::from_str("zmp_lead_s = 0.05").unwrap();
        assert_eq!(p.zmp_lead_s, 0.05);
        assert!(toml::from_str::<PlannerParams>("lead = 0.05").is_err());
    }

    #[test]
    fn a_flicker_of_the_human_stance_is_no_step() {
        // DS, a 40 ms "right support" (the left foot seemingly lifted), then a real left
        // support: only the left support is a step, counted from when it began.
        let timeline = [
            (0.0, Stance::DS),
            (1.0, Stance::RS),
            (1.04, Stance::LS),
            (1.6, Stance::DS),
        ];
        for predict in [false, true] {
            let mut p = planner();
            let r = run(&mut p, &timeline, 4.0, predict, &pelvis_mid);
            let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
            assert_eq!(lifts.len(), 1, "predict {predict}: {lifts:?}");
            assert_eq!(lifts[0].support, Foot::Left);
            assert!((lifts[0].human_t_s - 1.04).abs() < 1e-6, "{lifts:?}");
            assert!(r.out.iter().all(|o| o.robot_stance != Stance::RS));
        }
    }

    #[test]
    fn with_prediction_the_zmp_reference_stays_on_the_support_foot_until_touchdown() {
        // A walk with short double supports (60 ms, like CMU 07): the robot lands before the
        // predicted human touchdown, and while it stands on one foot the ZMP reference of the
        // tick never lies on the other (still swinging) foot.
        let timeline = walk(6, 0.45, 0.51);
        let mut p = planner();
        let r = run(&mut p, &timeline, 6.0, true, &pelvis_mid);
        let (l, rt) = feet();
        let sole = SoleGeometry::default();
        let lifts: Vec<_> = r.out.iter().filter_map(|o| o.lift).collect();
        assert!(lifts.len() >= 5, "{lifts:?}");
        let params = PlannerParams::default();
        let mut lifted_at = f64::NEG_INFINITY;
        for o in &r.out {
            if let Some(lift) = o.lift {
                lifted_at = lift.robot_t_s;
            }
            let support = match o.robot_stance {
                Stance::LS => (Foot::Left, l),
                Stance::RS => (Foot::Right, rt),
                Stance::DS => continue,
            };
            let poly = SupportPolygon::hull(&sole.corners_in_world(support.0, &support.1)).unwrap();
            assert!(
                poly.signed_distance_m(o.zmp_ref_in_world) > 0.0,
                "t = {}: reference {} off the support foot",
                o.t_s,
                o.zmp_ref_in_world
            );
            // The robot's touchdown is planned once the human's lift is confirmed (the robot
            // lifted on the prediction, the human follows; a lift counts after
            // `min_human_phase_s`).
            let confirm = params.predicted_lift_anticipation_s + params.min_human_phase_s;
            assert!(
                o.next_touchdown_s.is_some() || o.t_s <= lifted_at + confirm + 1e-6,
                "t = {}: no touchdown planned (lift at {lifted_at})",
                o.t_s
            );
        }
        // Every double support before a lift lasts at least the ZMP lead plus the minimum
        // phase, although the human's last 60 ms.
        let mut last_ds = None;
        for w in r.out.windows(2) {
            if w[0].robot_stance != Stance::DS && w[1].robot_stance == Stance::DS {
                last_ds = Some(w[1].t_s);
            }
            if let (Some(lift), Some(ds)) = (w[1].lift, last_ds) {
                assert!(
                    lift.robot_t_s - ds >= params.zmp_lead_s + params.min_phase_s - 1e-6,
                    "{lift:?} after touchdown at {ds}"
                );
            }
        }
    }
}
