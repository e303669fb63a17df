//! The peg-in-hole cell on Box2D: scene construction, stepping, state, reward.
//!
//! The scene's construction (bodies, shapes, springs) is in `sim/scene.rs`; this file
//! runs episodes on it as an [`Environment`].

use boxdd::{Snapshot, Vec2, World};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_env::{
    EnvError, EnvSpec, Environment, InstanceDescription, RowEnding, Step, StepInfo, Termination,
    TerminationRule, check_action, stop_charge,
};

use crate::config::{SPRING_COUNT, SimConfig, check_phi};

mod scene;
use scene::Scene;
pub use scene::surface_polygons_local;

/// Driver id in [`InstanceDescription::driver`].
pub const DRIVER: &str = "sim";
/// State dimension D (paper §IV-A).
pub const STATE_DIM: usize = 8;
/// Action dimension A.
pub const ACTION_DIM: usize = 3;

/// Names of the state dimensions, in order.
pub const STATE_NAMES: [&str; STATE_DIM] = [
    "wrist_x",
    "wrist_y",
    "wrist_bottom_x",
    "wrist_bottom_y",
    "gripper_x",
    "gripper_y",
    "peg_bottom_x",
    "peg_bottom_y",
];
/// Names of the action dimensions, in order.
pub const ACTION_NAMES: [&str; ACTION_DIM] = ["v_x", "v_y", "omega"];

fn box2d(operation: &'static str) -> impl Fn(boxdd::Error) -> EnvError {
    // Box2D only fails here if validated constants still make degenerate geometry.
    move |e| EnvError::invalid(format!("box2d ({operation})"), e.to_string())
}

/// The hole's frame: `t` along the surface, `n` its outward normal, both unit vectors in
/// world coordinates; the origin is the hole's entrance centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HoleFrame {
    pub t: [f32; 2],
    pub n: [f32; 2],
    /// Hole bottom-centre (the reward's target point), world coordinates.
    pub goal: [f32; 2],
}

impl HoleFrame {
    pub fn new(phi: f32, depth: f32) -> Self {
        let (s, c) = phi.sin_cos();
        HoleFrame {
            t: [c, s],
            n: [-s, c],
            goal: [depth * s, -depth * c],
        }
    }
    /// World point of hole-frame coordinates (along t, along n).
    pub fn to_world(&self, u: f32, h: f32) -> [f32; 2] {
        [u * self.t[0] + h * self.n[0], u * self.t[1] + h * self.n[1]]
    }
    /// Hole-frame coordinates (along t, along n) of a world point.
    pub fn to_hole(&self, p: [f32; 2]) -> [f32; 2] {
        [
            p[0] * self.t[0] + p[1] * self.t[1],
            p[0] * self.n[0] + p[1] * self.n[1],
        ]
    }
}

/// World-space outlines of everything in the scene at one instant, for drawing.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneGeometry {
    pub wrist: [[f32; 2]; 4],
    pub gripper: [[f32; 2]; 4],
    pub peg: [[f32; 2]; 4],
    /// (wrist anchor, gripper anchor) of each spring.
    pub springs: [([f32; 2], [f32; 2]); SPRING_COUNT],
    /// Static surface blocks (convex polygons), including the hole's bottom block.
    pub surface: Vec<Vec<[f32; 2]>>,
    /// The peg touches the surface.
    pub contact: bool,
}

struct Pose {
    p: [f32; 2],
    c: f32,
    s: f32,
}

impl Pose {
    fn apply(&self, l: [f32; 2]) -> [f32; 2] {
        [
            self.p[0] + self.c * l[0] - self.s * l[1],
            self.p[1] + self.s * l[0] + self.c * l[1],
        ]
    }
    fn angle(&self) -> f32 {
        self.s.atan2(self.c)
    }
}

fn step_world(world: &mut World, config: &SimConfig) -> Result<(), EnvError> {
    world
        .step(config.time_step, config.sub_steps as i32)
        .and_then(|done| done.into_result())
        .map(drop)
        .map_err(box2d("step"))
}

fn pose_from(p: [f32; 2], angle: f32) -> Pose {
    let (s, c) = angle.sin_cos();
    Pose { p, c, s }
}

/// What one read of the scene gives.
struct Observation {
    state: [f32; STATE_DIM],
    wrist_angle: f32,
    gripper_angle: f32,
}

/// A capture of one instant of an episode ([`PegInHoleSim::snapshot`]). Tied to the scene
/// it came from and to this thread (Box2D worlds are not `Send`).
pub struct SceneSnapshot {
    world: Snapshot,
    state: [f32; STATE_DIM],
    steps: usize,
    running: bool,
}

impl SceneSnapshot {
    /// The state at the snapshot.
    pub fn state(&self) -> &[f32; STATE_DIM] {
        &self.state
    }
    /// Whether the episode was still running (a step after it is refused).
    pub fn running(&self) -> bool {
        self.running
    }
}

impl std::fmt::Debug for SceneSnapshot {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SceneSnapshot")
            .field("steps", &self.steps)
            .field("running", &self.running)
            .finish_non_exhaustive()
    }
}

/// The soft-robot peg-in-hole simulator of paper §IV-A as an [`Environment`].
///
/// State (D = 8, scene units, hole entrance at the origin, world axes):
/// `[p_wrs, p_btm, p_grp, p_peg]` = wrist centroid, wrist bottom-centre, gripper centroid,
/// peg bottom-centre. Action (A = 3): the wrist's `[v_X, v_Y, ω]` in su/s and rad/s.
pub struct PegInHoleSim {
    config: SimConfig,
    phi: f64,
    frame: HoleFrame,
    spec: EnvSpec,
    scene: Scene,
    state: [f32; STATE_DIM],
    steps: usize,
    running: bool,
}

impl std::fmt::Debug for PegInHoleSim {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PegInHoleSim")
            .field("phi", &self.phi)
            .field("steps", &self.steps)
            .field("running", &self.running)
            .finish_non_exhaustive()
    }
}

impl PegInHoleSim {
    /// Builds the instance with hole orientation `phi` (rad, inside (−π/2, π/2)).
    pub fn new(config: SimConfig, phi: f64) -> Result<Self, EnvError> {
        check_phi(phi)?;
        config.validate()?;
        let phi32 = phi as f32;
        let frame = HoleFrame::new(phi32, config.hole_depth);
        let spec = EnvSpec {
            state_dim: STATE_DIM,
            action_dim: ACTION_DIM,
            action_low: vec![
                -config.max_linear_speed,
                -config.max_linear_speed,
                -config.max_angular_speed,
            ],
            action_high: vec![
                config.max_linear_speed,
                config.max_linear_speed,
                config.max_angular_speed,
            ],
            max_steps: config.max_steps,
            control_hz: 1.0 / config.control_period(),
            state_names: STATE_NAMES.iter().map(|s| s.to_string()).collect(),
            action_names: ACTION_NAMES.iter().map(|s| s.to_string()).collect(),
        };
        // Build once now so that geometry Box2D refuses is reported by `new`, not `reset`.
        let start = frame.to_world(0.0, config.init_height_max);
        let wrist = [start[0], start[1] + config.wrist_to_peg_bottom()];
        let mut scene = Scene::build(&config, phi32, wrist, 0.0)?;
        let obs = observe(&mut scene, &config)?;
        Ok(PegInHoleSim {
            config,
            phi,
            frame,
            spec,
            scene,
            state: obs.state,
            steps: 0,
            running: false,
        })
    }

    /// Rebuilds an instance from its description (as written into reports and models).
    pub fn from_description(description: &InstanceDescription) -> Result<Self, EnvError> {
        if description.driver != DRIVER {
            return Err(EnvError::invalid(
                "driver",
                format!("is {:?}, this simulator is {DRIVER:?}", description.driver),
            ));
        }
        let config = SimConfig::from_params(&description.params)?;
        PegInHoleSim::new(config, description.phi)
    }

    pub fn config(&self) -> &SimConfig {
        &self.config
    }
    pub fn phi(&self) -> f64 {
        self.phi
    }
    pub fn hole_frame(&self) -> HoleFrame {
        self.frame
    }
    /// The latest state.
    pub fn state(&self) -> &[f32; STATE_DIM] {
        &self.state
    }
    /// Control steps taken in this episode.
    pub fn steps_taken(&self) -> usize {
        self.steps
    }

    /// Distance from the peg's bottom-centre to the hole's bottom-centre (su).
    pub fn peg_to_hole(&self, state: &[f32]) -> f32 {
        peg_to_goal(&self.frame, state)
    }

    /// The reward of arriving in `state` (a pure function of the state, so predicted
    /// states can be scored): −scale·(‖p_peg − p_hole‖ + w·|⟨p_grp − p_hole, t⟩|). The
    /// second term is the gripper centroid's distance from the hole axis: with the peg's
    /// bottom at the hole, it is zero only when the peg is aligned with the axis.
    pub fn reward_of(&self, state: &[f32]) -> f32 {
        reward_of(&self.config, &self.frame, state)
    }

    /// Starts an episode with the arm in its rest pose, the peg's bottom-centre at `peg`
    /// (world, su) and the wrist tilted by `wrist_angle` from the vertical (rad); the
    /// gripper then settles on its springs. `reset(seed)` draws these from the config's
    /// initial distribution; this entry point lets tests and demonstrations pose the arm.
    pub fn reset_to_pose(&mut self, peg: [f32; 2], wrist_angle: f32) -> Result<Vec<f32>, EnvError> {
        for (i, v) in peg.iter().enumerate() {
            if !v.is_finite() {
                return Err(EnvError::invalid(
                    format!("peg[{i}]"),
                    format!("{v} is not finite"),
                ));
            }
        }
        if !wrist_angle.is_finite() || wrist_angle.abs() >= std::f32::consts::PI {
            return Err(EnvError::invalid(
                "wrist_angle",
                format!("{wrist_angle} is not a finite angle inside (-pi, pi)"),
            ));
        }
        let c = &self.config;
        let reach = c.wrist_to_peg_bottom();
        let (s, co) = wrist_angle.sin_cos();
        let wrist = [peg[0] - reach * s, peg[1] + reach * co];
        self.running = false;
        self.scene = Scene::build(c, self.phi as f32, wrist, wrist_angle)?;
        for _ in 0..c.settle_steps {
            step_world(&mut self.scene.world, c)?;
        }
        self.state = observe(&mut self.scene, &self.config)?.state;
        self.steps = 0;
        self.running = true;
        Ok(self.state.to_vec())
    }

    /// The whole scene now — bodies with their velocities, springs, contacts and the
    /// solver's warm-start caches (Box2D's in-place snapshot) — with the episode's step
    /// count. [`PegInHoleSim::restore`] returns to it exactly: stepping after a restore
    /// gives the same bits as stepping from the moment of the snapshot. This is what a
    /// perfect model of the instance starts its imagined rollouts from (`transam sim eval
    /// --policy oracle`).
    pub fn snapshot(&self) -> Result<SceneSnapshot, EnvError> {
        Ok(SceneSnapshot {
            world: self.scene.world.snapshot().map_err(box2d("snapshot"))?,
            state: self.state,
            steps: self.steps,
            running: self.running,
        })
    }

    /// Returns the scene to `snapshot`, which must come from this episode: `reset` builds
    /// a new scene, and a snapshot of an earlier one is refused.
    pub fn restore(&mut self, snapshot: &SceneSnapshot) -> Result<(), EnvError> {
        self.scene
            .world
            .restore(&snapshot.world)
            .map_err(|e| match e {
                boxdd::Error::ForeignSnapshot => EnvError::invalid(
                    "snapshot",
                    "was taken in another episode (reset builds a new scene); take one after the reset",
                ),
                other => box2d("restore")(other),
            })?;
        self.state = snapshot.state;
        self.steps = snapshot.steps;
        self.running = snapshot.running;
        Ok(())
    }

    /// World outlines of the bodies and springs now, for drawing.
    pub fn geometry(&mut self) -> Result<SceneGeometry, EnvError> {
        let c = &self.config;
        let wp = self.scene.pose(self.scene.wrist)?;
        let gp = self.scene.pose(self.scene.gripper)?;
        let rect = |pose: &Pose, x0: f32, y0: f32, x1: f32, y1: f32| {
            [
                pose.apply([x0, y0]),
                pose.apply([x1, y0]),
                pose.apply([x1, y1]),
                pose.apply([x0, y1]),
            ]
        };
        let (whw, whh) = (c.wrist_half_width, c.wrist_half_height);
        let (ghw, ghh) = (c.gripper_half_width, c.gripper_half_height);
        let (phw, pl) = (c.peg_half_width, c.peg_length);
        let springs = c
            .springs
            .map(|s| (wp.apply(s.wrist_anchor), gp.apply(s.gripper_anchor)));
        let surface_pose = pose_from([0.0, 0.0], self.phi as f32);
        let surface = surface_polygons_local(c)
            .into_iter()
            .map(|poly| poly.into_iter().map(|p| surface_pose.apply(p)).collect())
            .collect();
        let contact = contact_stats(&mut self.scene)?.0 > 0;
        Ok(SceneGeometry {
            wrist: rect(&wp, -whw, -whh, whw, whh),
            gripper: rect(&gp, -ghw, -ghh, ghw, ghh),
            peg: rect(&gp, -phw, -ghh - pl, phw, -ghh),
            springs,
            surface,
            contact,
        })
    }
}

fn peg_to_goal(frame: &HoleFrame, s: &[f32]) -> f32 {
    let dx = s[6] - frame.goal[0];
    let dy = s[7] - frame.goal[1];
    (dx * dx + dy * dy).sqrt()
}

fn reward_of(config: &SimConfig, frame: &HoleFrame, s: &[f32]) -> f32 {
    let distance = peg_to_goal(frame, s);
    let axis_offset =
        ((s[4] - frame.goal[0]) * frame.t[0] + (s[5] - frame.goal[1]) * frame.t[1]).abs();
    -config.reward_scale * (distance + config.alignment_weight * axis_offset)
}

/// How a state ends an episode, judged from the state alone (so that `step` and the
/// planner's predicate, [`Environment::termination_batch`], apply the same rule).
#[derive(Debug, Clone, Copy, PartialEq)]
enum Ending {
    Success,
    /// Spring `spring` is `deflection` su from its rest length, above the limit.
    Spring {
        spring: usize,
        deflection: f32,
    },
    /// The peg's bottom is `distance` su from the hole's entrance, above the limit.
    Distance {
        distance: f32,
    },
}

/// The pose of a rigid body from two of its points: `centre` and `below`, the point
/// `depth` below the centre in the body's frame.
fn pose_from_points(centre: [f32; 2], below: [f32; 2]) -> Pose {
    let (dx, dy) = (below[0] - centre[0], below[1] - centre[1]);
    let len = (dx * dx + dy * dy).sqrt();
    if len > 0.0 && len.is_finite() {
        // below − centre = R(θ)·(0, −depth) = depth·(sin θ, −cos θ).
        Pose {
            p: centre,
            s: dx / len,
            c: -dy / len,
        }
    } else {
        Pose {
            p: centre,
            s: 0.0,
            c: 1.0,
        }
    }
}

/// The largest spring deflection (su from rest) in state `s`, and which spring.
fn max_deflection(config: &SimConfig, s: &[f32]) -> (usize, f32) {
    let wrist = pose_from_points([s[0], s[1]], [s[2], s[3]]);
    let gripper = pose_from_points([s[4], s[5]], [s[6], s[7]]);
    let mut worst = (0, 0.0f32);
    for (i, spring) in config.springs.iter().enumerate() {
        let a = wrist.apply(spring.wrist_anchor);
        let b = gripper.apply(spring.gripper_anchor);
        let len = ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt();
        let d = (len - spring.rest_length).abs();
        if d > worst.1 {
            worst = (i, d);
        }
    }
    worst
}

/// Whether arriving in state `s` ends the episode (success first, then the safety limits,
/// each scaled by `limit_scale`: 1 in `step`, 1 − the planner's safety margin in the
/// predicate).
fn ending_of(config: &SimConfig, frame: &HoleFrame, s: &[f32], limit_scale: f32) -> Option<Ending> {
    if peg_to_goal(frame, s) < config.success_threshold {
        return Some(Ending::Success);
    }
    let (spring, deflection) = max_deflection(config, s);
    // Written as "within", so that a non-finite (diverged) prediction is not within.
    let springs_within = deflection <= config.max_spring_deflection * limit_scale;
    if !springs_within {
        return Some(Ending::Spring { spring, deflection });
    }
    let distance = (s[6] * s[6] + s[7] * s[7]).sqrt();
    let peg_within = distance <= config.max_peg_distance * limit_scale;
    if !peg_within {
        return Some(Ending::Distance { distance });
    }
    None
}

fn observe(scene: &mut Scene, config: &SimConfig) -> Result<Observation, EnvError> {
    let wp = scene.pose(scene.wrist)?;
    let gp = scene.pose(scene.gripper)?;
    let btm = wp.apply([0.0, -config.wrist_half_height]);
    let peg = gp.apply([0.0, -config.gripper_half_height - config.peg_length]);
    Ok(Observation {
        state: [
            wp.p[0], wp.p[1], btm[0], btm[1], gp.p[0], gp.p[1], peg[0], peg[1],
        ],
        wrist_angle: wp.angle(),
        gripper_angle: gp.angle(),
    })
}

/// (touching manifold points, summed normal impulse) of the gripper body's contacts — the
/// gripper and peg can only touch the static surface (the wrist is kinematic and
/// joined bodies do not collide).
fn contact_stats(scene: &mut Scene) -> Result<(usize, f32), EnvError> {
    let body = scene.world.body(scene.gripper).map_err(box2d("contacts"))?;
    let contacts = body.contact_data().map_err(box2d("contacts"))?;
    let mut points = 0;
    let mut impulse = 0.0;
    for c in &contacts {
        for p in c.manifold.points() {
            points += 1;
            impulse += p.total_normal_impulse;
        }
    }
    Ok((points, impulse))
}

impl Environment for PegInHoleSim {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn describe(&self) -> InstanceDescription {
        InstanceDescription {
            driver: DRIVER.to_string(),
            phi: self.phi,
            params: self.config.to_params(),
        }
    }

    fn reset(&mut self, seed: u64) -> Result<Vec<f32>, EnvError> {
        let c = &self.config;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let u = rng.random_range(-c.init_tangent_range..=c.init_tangent_range);
        let h = rng.random_range(c.init_height_min..=c.init_height_max);
        let tilt = rng.random_range(-c.init_tilt_range..=c.init_tilt_range);
        let peg = self.frame.to_world(u, h);
        self.reset_to_pose(peg, tilt)
    }

    fn step(&mut self, action: &[f32]) -> Result<Step, EnvError> {
        if !self.running {
            return Err(EnvError::NotRunning);
        }
        check_action(&self.spec, action)?;
        let c = &self.config;
        {
            let mut wrist = self
                .scene
                .world
                .body(self.scene.wrist)
                .map_err(box2d("wrist"))?;
            wrist
                .set_linear_velocity(Vec2::new(action[0], action[1]))
                .map_err(box2d("wrist velocity"))?;
            wrist
                .set_angular_velocity(action[2])
                .map_err(box2d("wrist velocity"))?;
        }
        for _ in 0..c.physics_steps_per_control {
            step_world(&mut self.scene.world, c)?;
        }
        self.steps += 1;
        let obs = observe(&mut self.scene, c)?;
        self.state = obs.state;
        let (contact_points, normal_impulse) = contact_stats(&mut self.scene)?;
        let mut max_spring_force = 0.0f32;
        for &j in &self.scene.joints {
            let f = self
                .scene
                .world
                .joint(j)
                .and_then(|j| j.constraint_force())
                .map_err(box2d("spring force"))?;
            max_spring_force = max_spring_force.max((f.x * f.x + f.y * f.y).sqrt());
        }

        let distance = peg_to_goal(&self.frame, &obs.state);
        let ending = ending_of(c, &self.frame, &obs.state, 1.0);
        let success = ending == Some(Ending::Success);
        let termination = match ending {
            Some(Ending::Success) => Some(Termination::Success),
            Some(Ending::Spring { spring, deflection }) => Some(Termination::Safety {
                reason: format!(
                    "spring {spring} deflected {deflection:.3} su from rest (limit {})",
                    c.max_spring_deflection
                ),
            }),
            Some(Ending::Distance { distance }) => Some(Termination::Safety {
                reason: format!(
                    "peg {distance:.3} su from the hole (limit {})",
                    c.max_peg_distance
                ),
            }),
            None if self.steps >= c.max_steps => Some(Termination::StepLimit),
            None => None,
        };
        let done = termination.is_some();
        if done {
            self.running = false;
        }
        let peg_angle_error = obs.gripper_angle - self.phi as f32;
        // A safety stop charges the rest of the episode (`stop_charge`); the planner's
        // predicate charges the same.
        let mut reward = reward_of(c, &self.frame, &obs.state);
        if termination.as_ref().is_some_and(Termination::is_abort) {
            reward += stop_charge(reward, c.max_steps, self.steps);
        }
        Ok(Step {
            state: obs.state.to_vec(),
            reward,
            done,
            info: StepInfo {
                success,
                contact: contact_points > 0,
                termination,
                raw: vec![
                    ("peg_to_hole".into(), f64::from(distance)),
                    ("contact_points".into(), contact_points as f64),
                    ("normal_impulse".into(), f64::from(normal_impulse)),
                    ("max_spring_force".into(), f64::from(max_spring_force)),
                    (
                        "max_spring_deflection".into(),
                        f64::from(max_deflection(c, &obs.state).1),
                    ),
                    ("wrist_angle".into(), f64::from(obs.wrist_angle)),
                    ("gripper_angle".into(), f64::from(obs.gripper_angle)),
                    ("peg_angle_error".into(), f64::from(peg_angle_error)),
                ],
            },
        })
    }

    fn reward_batch(
        &self,
        _states: &[f32],
        _actions: &[f32],
        next_states: &[f32],
        out: &mut [f32],
    ) {
        for (r, s) in out.iter_mut().zip(next_states.chunks_exact(STATE_DIM)) {
            *r = reward_of(&self.config, &self.frame, s);
        }
    }

    fn termination_batch(
        &self,
        _states: &[f32],
        _actions: &[f32],
        next_states: &[f32],
        steps_after: usize,
        limit_margin: f32,
        ends: &mut [Option<f32>],
    ) -> Result<(), EnvError> {
        let c = &self.config;
        let rule = TerminationRule {
            driver: DRIVER,
            state_dim: STATE_DIM,
            max_steps: c.max_steps,
        };
        rule.apply(
            next_states,
            steps_after,
            limit_margin,
            ends,
            |s, limit_scale| {
                Some(match ending_of(c, &self.frame, s, limit_scale)? {
                    Ending::Success => RowEnding::Success,
                    Ending::Spring { .. } | Ending::Distance { .. } => RowEnding::SafetyStop {
                        reward: reward_of(c, &self.frame, s),
                    },
                })
            },
        )
    }
}
