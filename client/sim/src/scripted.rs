//! Reference policies: a scripted insertion controller that uses the true state and the
//! instance's φ (the proof that every instance is solvable), and uniform random actions.

use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use transam_env::{EnvError, EnvSpec, Environment, Termination};

use crate::config::{SimConfig, check_phi};
use crate::sim::{HoleFrame, PegInHoleSim};

/// Hand-written insertion controller. Phase 1 turns the wrist to the hole's angle φ and
/// brings the peg's bottom-centre to a point on the hole axis `approach_height` above the
/// entrance; phase 2 (entered once aligned there) pushes the peg down the axis while
/// correcting the lateral offset.
#[derive(Debug, Clone)]
pub struct ScriptedController {
    phi: f32,
    frame: HoleFrame,
    hole_depth: f32,
    max_linear_speed: f32,
    max_angular_speed: f32,
    /// Peg height above the entrance from which insertion starts (su).
    pub approach_height: f32,
    /// Proportional gain on position errors (1/s).
    pub position_gain: f32,
    /// Proportional gain on the wrist angle error (1/s).
    pub angle_gain: f32,
    /// Insertion speed along the hole axis (su/s).
    pub insert_speed: f32,
    /// Lateral (su) and angular (rad) tolerance to start inserting.
    pub lateral_tolerance: f32,
    pub angle_tolerance: f32,
    inserting: bool,
}

impl ScriptedController {
    /// A controller for the instance `sim` runs.
    pub fn new(sim: &PegInHoleSim) -> Self {
        Self::build(sim.config(), sim.phi() as f32)
    }

    /// A controller for the instance (config, φ).
    pub fn for_instance(config: &SimConfig, phi: f64) -> Result<Self, EnvError> {
        check_phi(phi)?;
        config.validate()?;
        Ok(Self::build(config, phi as f32))
    }

    fn build(config: &SimConfig, phi: f32) -> Self {
        ScriptedController {
            phi,
            frame: HoleFrame::new(phi, config.hole_depth),
            hole_depth: config.hole_depth,
            max_linear_speed: config.max_linear_speed,
            max_angular_speed: config.max_angular_speed,
            approach_height: 0.25,
            position_gain: 4.0,
            angle_gain: 4.0,
            insert_speed: 0.5,
            lateral_tolerance: 0.012,
            angle_tolerance: 0.02,
            inserting: false,
        }
    }

    /// Forgets the phase; call at every episode start.
    pub fn reset(&mut self) {
        self.inserting = false;
    }

    /// True once the controller is pushing the peg into the hole.
    pub fn is_inserting(&self) -> bool {
        self.inserting
    }

    /// The action for `state` (length 8), within the action bounds.
    pub fn act(&mut self, state: &[f32]) -> [f32; 3] {
        let (wrs, btm, peg) = (
            [state[0], state[1]],
            [state[2], state[3]],
            [state[6], state[7]],
        );
        // The wrist's +y axis is btm → wrs; its angle from the vertical.
        let wrist_angle = (-(wrs[0] - btm[0])).atan2(wrs[1] - btm[1]);
        let angle_error = self.phi - wrist_angle;
        let omega =
            (self.angle_gain * angle_error).clamp(-self.max_angular_speed, self.max_angular_speed);

        let [et, en] = self.frame.to_hole(peg);
        if !self.inserting
            && et.abs() < self.lateral_tolerance
            && angle_error.abs() < self.angle_tolerance
            && (en - self.approach_height).abs() < 0.05
        {
            self.inserting = true;
        }
        let vt = (-self.position_gain * et).clamp(-self.max_linear_speed, self.max_linear_speed);
        let vn = if self.inserting {
            -self
                .insert_speed
                .min(self.position_gain * (en + self.hole_depth).max(0.0))
        } else {
            (self.position_gain * (self.approach_height - en))
                .clamp(-self.max_linear_speed, self.max_linear_speed)
        };
        let v_peg = self.frame.to_world(vt, vn);
        // The peg bottom moves with the wrist: v_peg = v_wrist + ω × r, r = peg − wrist.
        let r = [peg[0] - wrs[0], peg[1] - wrs[1]];
        let mut v = [v_peg[0] + omega * r[1], v_peg[1] - omega * r[0]];
        let largest = v[0].abs().max(v[1].abs());
        if largest > self.max_linear_speed {
            let k = self.max_linear_speed / largest;
            v = [v[0] * k, v[1] * k];
        }
        [v[0], v[1], omega]
    }
}

/// Uniform random actions within the bounds, from a seeded ChaCha8 stream.
#[derive(Debug, Clone)]
pub struct RandomPolicy {
    rng: ChaCha8Rng,
    low: Vec<f32>,
    high: Vec<f32>,
}

impl RandomPolicy {
    pub fn new(spec: &EnvSpec, seed: u64) -> Self {
        RandomPolicy {
            rng: ChaCha8Rng::seed_from_u64(seed),
            low: spec.action_low.clone(),
            high: spec.action_high.clone(),
        }
    }

    /// Writes one action into `out` (length A).
    pub fn act_into(&mut self, out: &mut [f32]) {
        for ((o, &lo), &hi) in out.iter_mut().zip(&self.low).zip(&self.high) {
            *o = self.rng.random_range(lo..=hi);
        }
    }
}

/// A deliberately naive baseline: drives the peg's bottom-centre straight at the hole's
/// bottom-centre (`v = gain · (p_hole − p_peg)`, clipped) and never turns the wrist. It
/// shows which instances need the wrist's rotation and a model of the contact.
#[derive(Debug, Clone)]
pub struct StraightToHole {
    goal: [f32; 2],
    gain: f32,
    max_linear_speed: f32,
}

impl StraightToHole {
    pub fn new(sim: &PegInHoleSim) -> Self {
        StraightToHole {
            goal: sim.hole_frame().goal,
            gain: 4.0,
            max_linear_speed: sim.config().max_linear_speed,
        }
    }

    pub fn act(&self, state: &[f32]) -> [f32; 3] {
        let v = self.max_linear_speed;
        [
            (self.gain * (self.goal[0] - state[6])).clamp(-v, v),
            (self.gain * (self.goal[1] - state[7])).clamp(-v, v),
            0.0,
        ]
    }
}

/// How one policy episode went ([`run_episode`]).
#[derive(Debug, Clone)]
pub struct EpisodeSummary {
    /// The success condition held at the last step.
    pub success: bool,
    pub termination: Option<Termination>,
    pub steps: usize,
    /// The peg touched the surface at some step.
    pub touched: bool,
    /// The closest the peg's bottom came to the hole's bottom-centre (su).
    pub min_distance: f32,
}

/// Runs one episode from `reset(seed)` to its end, asking `act(sim, state)` for every
/// action (the policy gets the simulator too: a planner that rolls out in the scene does).
pub fn run_episode<E: From<EnvError>>(
    sim: &mut PegInHoleSim,
    seed: u64,
    mut act: impl FnMut(&mut PegInHoleSim, &[f32]) -> Result<[f32; 3], E>,
) -> Result<EpisodeSummary, E> {
    let mut state = sim.reset(seed)?;
    let (mut touched, mut min_distance) = (false, f32::INFINITY);
    loop {
        let action = act(sim, &state)?;
        let step = sim.step(&action)?;
        state = step.state;
        touched |= step.info.contact;
        min_distance = min_distance.min(sim.peg_to_hole(&state));
        if step.done {
            return Ok(EpisodeSummary {
                success: step.info.success,
                termination: step.info.termination,
                steps: sim.steps_taken(),
                touched,
                min_distance,
            });
        }
    }
}
