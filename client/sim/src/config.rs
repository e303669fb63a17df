//! Every constant of the simulated cell, in one serialisable, validated struct.
//!
//! Units: lengths in *scene units* (su) — Box2D metres of a cell scaled up so that bodies
//! are O(1) (Box2D is tuned for objects of 0.1–10 m; its linear slop is 0.005 m). Masses
//! in kg, times in s, angles in rad, spring stiffness as a natural frequency in Hz.
//! The world frame has +y up; gravity points along −y; the hole's entrance centre is the
//! origin, so the state is already "relative to the hole".

use serde::{Deserialize, Serialize};
use transam_env::EnvError;

/// Number of springs between wrist and gripper (paper §IV-A: "eight springs").
pub const SPRING_COUNT: usize = 8;

/// One spring: a Box2D distance joint with its spring enabled.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SpringConfig {
    /// Anchor on the wrist, in the wrist's body frame (su).
    pub wrist_anchor: [f32; 2],
    /// Anchor on the gripper, in the gripper's body frame (su).
    pub gripper_anchor: [f32; 2],
    /// Rest length (su). Equal to the anchor distance in the rest pose: no pre-tension.
    pub rest_length: f32,
    /// Stiffness as Box2D's natural frequency of the joint axis (Hz).
    pub hertz: f32,
    /// Damping ratio (1 = critical).
    pub damping_ratio: f32,
}

/// Every constant of the peg-in-hole cell. `Default` is the documented, tuned setting
/// (`docs/simulator.md` says why each value is what it is).
///
/// In JSON, fields left out keep their defaults, so a file can override a few constants.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    // --- World and integration ---------------------------------------------------------
    /// Gravity magnitude along world −y (su/s²). The cell is vertical, as the real one.
    pub gravity: f32,
    /// Box2D time step (s).
    pub time_step: f32,
    /// Box2D sub-steps per time step (soft-step solver iterations).
    pub sub_steps: u32,
    /// Box2D steps per control step: the control period is `time_step × this`.
    pub physics_steps_per_control: u32,
    /// Box2D steps run at reset with the wrist still, so the gripper settles on its
    /// springs before the first state is observed.
    pub settle_steps: u32,

    // --- Bodies --------------------------------------------------------------------------
    /// Wrist box half width / half height (su). Kinematic: moved by the commanded velocity.
    pub wrist_half_width: f32,
    pub wrist_half_height: f32,
    /// Gripper box half width / half height (su). Dynamic, hangs on the springs.
    pub gripper_half_width: f32,
    pub gripper_half_height: f32,
    /// Gripper mass (kg), without the peg.
    pub gripper_mass: f32,
    /// Rest gap between the wrist's bottom face and the gripper's top face (su).
    pub spring_gap: f32,
    /// Peg half width and length (su); a fixture of the gripper body below its bottom face.
    pub peg_half_width: f32,
    pub peg_length: f32,
    /// Peg mass (kg).
    pub peg_mass: f32,
    /// The eight springs.
    pub springs: [SpringConfig; SPRING_COUNT],

    // --- Surface and hole ---------------------------------------------------------------
    /// Hole width minus peg width (su): the total radial play.
    pub hole_clearance: f32,
    /// Hole depth below the surface (su).
    pub hole_depth: f32,
    /// Size of the 45° chamfer at each lip of the hole (su); 0 for a sharp edge.
    pub hole_chamfer: f32,
    /// Length of each surface block beside the hole, along the surface (su).
    pub surface_block_length: f32,
    /// Thickness of the surface blocks (su); must exceed the hole depth.
    pub surface_thickness: f32,

    // --- Materials ------------------------------------------------------------------------
    /// Coulomb friction coefficient of every shape (Box2D mixes by geometric mean).
    pub friction: f32,
    /// Restitution of every shape.
    pub restitution: f32,

    // --- Action ---------------------------------------------------------------------------
    /// Bound on |v_X| and |v_Y| of the wrist (su/s).
    pub max_linear_speed: f32,
    /// Bound on |ω| of the wrist (rad/s).
    pub max_angular_speed: f32,

    // --- Episode, reward, success -----------------------------------------------------
    /// Control steps after which an episode ends.
    pub max_steps: usize,
    /// Success when the peg's bottom-centre is this close to the hole's bottom-centre (su).
    pub success_threshold: f32,
    /// Weight of the misalignment term of the reward (distance of the gripper centroid
    /// from the hole axis, su) relative to the peg-to-hole distance.
    pub alignment_weight: f32,
    /// Multiplies the reward: r = −scale · (‖p_peg − p_hole‖ + w · |axis offset of p_grp|).
    pub reward_scale: f32,

    // --- Initial condition (per seed) ------------------------------------------------
    /// Peg bottom-centre starts at u·t + h·n in the hole frame (t along the surface, n
    /// its outward normal) with u ~ U(−range, range)…
    pub init_tangent_range: f32,
    /// … and h ~ U(min, max) above the surface (su).
    pub init_height_min: f32,
    pub init_height_max: f32,
    /// The wrist starts tilted by U(−range, range) from the world vertical (rad).
    pub init_tilt_range: f32,

    // --- Safety -----------------------------------------------------------------------
    /// A spring stretched or compressed by more than this from its rest length ends the
    /// episode (the "force too strong" stop of the real cell) (su).
    pub max_spring_deflection: f32,
    /// The peg more than this far from the hole's entrance ends the episode (su).
    pub max_peg_distance: f32,
}

impl Default for SimConfig {
    fn default() -> Self {
        let wrist_half_width = 0.6;
        let wrist_half_height = 0.15;
        let gripper_half_width = 0.4;
        let gripper_half_height = 0.15;
        let spring_gap = 0.3;
        let springs = default_springs(wrist_half_height, gripper_half_height, spring_gap, 5.0, 0.7);
        SimConfig {
            gravity: 9.81,
            time_step: 1.0 / 60.0,
            sub_steps: 4,
            physics_steps_per_control: 6,
            settle_steps: 30,
            wrist_half_width,
            wrist_half_height,
            gripper_half_width,
            gripper_half_height,
            gripper_mass: 1.0,
            spring_gap,
            peg_half_width: 0.1,
            peg_length: 0.8,
            peg_mass: 0.2,
            springs,
            hole_clearance: 0.04,
            hole_depth: 0.5,
            hole_chamfer: 0.0,
            surface_block_length: 3.0,
            surface_thickness: 1.0,
            friction: 0.3,
            restitution: 0.0,
            max_linear_speed: 1.0,
            max_angular_speed: 1.0,
            max_steps: 50,
            success_threshold: 0.2,
            alignment_weight: 1.0,
            reward_scale: 1.0,
            init_tangent_range: 0.8,
            init_height_min: 0.6,
            init_height_max: 1.2,
            init_tilt_range: 0.2,
            max_spring_deflection: 0.2,
            max_peg_distance: 3.0,
        }
    }
}

/// The default spring layout: four vertical springs at x = ±0.15, ±0.45 and two X braces
/// (wrist ±0.45 ↔ gripper ±0.15 and wrist ±0.15 ↔ gripper ±0.45). Vertical springs alone
/// would form a parallelogram with no shear stiffness; the braces give it.
pub fn default_springs(
    wrist_half_height: f32,
    gripper_half_height: f32,
    gap: f32,
    hertz: f32,
    damping_ratio: f32,
) -> [SpringConfig; SPRING_COUNT] {
    let pairs: [(f32, f32); SPRING_COUNT] = [
        (-0.45, -0.45),
        (-0.15, -0.15),
        (0.15, 0.15),
        (0.45, 0.45),
        (-0.45, -0.15),
        (-0.15, -0.45),
        (0.15, 0.45),
        (0.45, 0.15),
    ];
    pairs.map(|(xw, xg)| {
        let dx = xg - xw;
        SpringConfig {
            wrist_anchor: [xw, -wrist_half_height],
            gripper_anchor: [xg, gripper_half_height],
            rest_length: (dx * dx + gap * gap).sqrt(),
            hertz,
            damping_ratio,
        }
    })
}

fn positive(field: &str, v: f32) -> Result<(), EnvError> {
    if !v.is_finite() {
        return Err(EnvError::invalid(field, format!("{v} is not finite")));
    }
    if v <= 0.0 {
        return Err(EnvError::invalid(field, format!("{v} must be positive")));
    }
    Ok(())
}

fn non_negative(field: &str, v: f32) -> Result<(), EnvError> {
    if !v.is_finite() {
        return Err(EnvError::invalid(field, format!("{v} is not finite")));
    }
    if v < 0.0 {
        return Err(EnvError::invalid(
            field,
            format!("{v} must not be negative"),
        ));
    }
    Ok(())
}

fn finite(field: &str, v: f32) -> Result<(), EnvError> {
    if !v.is_finite() {
        return Err(EnvError::invalid(field, format!("{v} is not finite")));
    }
    Ok(())
}

fn at_least_one(field: &str, v: u64) -> Result<(), EnvError> {
    if v == 0 {
        return Err(EnvError::invalid(field, "must be at least 1"));
    }
    Ok(())
}

/// Checks φ: finite and strictly inside (−π/2, π/2) (at ±π/2 the surface is vertical).
pub fn check_phi(phi: f64) -> Result<(), EnvError> {
    if !phi.is_finite() {
        return Err(EnvError::invalid("phi", format!("{phi} is not finite")));
    }
    if phi.abs() >= std::f64::consts::FRAC_PI_2 {
        return Err(EnvError::invalid(
            "phi",
            format!("{phi} rad is outside the open interval (-pi/2, pi/2)"),
        ));
    }
    Ok(())
}

impl SimConfig {
    /// Rejects any value Box2D or the task cannot use, naming the field.
    pub fn validate(&self) -> Result<(), EnvError> {
        non_negative("gravity", self.gravity)?;
        positive("time_step", self.time_step)?;
        if self.time_step > 0.1 {
            return Err(EnvError::invalid(
                "time_step",
                format!(
                    "{} s is too coarse for the springs (at most 0.1)",
                    self.time_step
                ),
            ));
        }
        at_least_one("sub_steps", u64::from(self.sub_steps))?;
        if self.sub_steps > 64 {
            return Err(EnvError::invalid("sub_steps", "at most 64"));
        }
        at_least_one(
            "physics_steps_per_control",
            u64::from(self.physics_steps_per_control),
        )?;
        positive("wrist_half_width", self.wrist_half_width)?;
        positive("wrist_half_height", self.wrist_half_height)?;
        positive("gripper_half_width", self.gripper_half_width)?;
        positive("gripper_half_height", self.gripper_half_height)?;
        positive("gripper_mass", self.gripper_mass)?;
        positive("spring_gap", self.spring_gap)?;
        positive("peg_half_width", self.peg_half_width)?;
        positive("peg_length", self.peg_length)?;
        positive("peg_mass", self.peg_mass)?;
        if self.peg_half_width > self.gripper_half_width {
            return Err(EnvError::invalid(
                "peg_half_width",
                "the peg must not be wider than the gripper",
            ));
        }
        for (i, s) in self.springs.iter().enumerate() {
            let f = |name: &str| format!("springs[{i}].{name}");
            finite(&f("wrist_anchor[0]"), s.wrist_anchor[0])?;
            finite(&f("wrist_anchor[1]"), s.wrist_anchor[1])?;
            finite(&f("gripper_anchor[0]"), s.gripper_anchor[0])?;
            finite(&f("gripper_anchor[1]"), s.gripper_anchor[1])?;
            positive(&f("rest_length"), s.rest_length)?;
            positive(&f("hertz"), s.hertz)?;
            positive(&f("damping_ratio"), s.damping_ratio)?;
            // Box2D's soft step needs the spring well below the sub-step rate.
            let sub_rate = self.sub_steps as f32 / self.time_step;
            if s.hertz > 0.25 * sub_rate {
                return Err(EnvError::invalid(
                    f("hertz"),
                    format!(
                        "{} Hz is above a quarter of the sub-step rate ({sub_rate} Hz)",
                        s.hertz
                    ),
                ));
            }
        }
        positive("hole_clearance", self.hole_clearance)?;
        positive("hole_depth", self.hole_depth)?;
        non_negative("hole_chamfer", self.hole_chamfer)?;
        if self.hole_chamfer >= self.hole_depth {
            return Err(EnvError::invalid(
                "hole_chamfer",
                "must be smaller than hole_depth",
            ));
        }
        positive("surface_block_length", self.surface_block_length)?;
        if self.hole_chamfer >= self.surface_block_length {
            return Err(EnvError::invalid(
                "hole_chamfer",
                "must be smaller than surface_block_length",
            ));
        }
        positive("surface_thickness", self.surface_thickness)?;
        if self.surface_thickness <= self.hole_depth {
            return Err(EnvError::invalid(
                "surface_thickness",
                "must exceed hole_depth (the hole needs a bottom)",
            ));
        }
        non_negative("friction", self.friction)?;
        non_negative("restitution", self.restitution)?;
        if self.restitution > 1.0 {
            return Err(EnvError::invalid("restitution", "must be at most 1"));
        }
        positive("max_linear_speed", self.max_linear_speed)?;
        positive("max_angular_speed", self.max_angular_speed)?;
        at_least_one("max_steps", self.max_steps as u64)?;
        positive("success_threshold", self.success_threshold)?;
        non_negative("alignment_weight", self.alignment_weight)?;
        positive("reward_scale", self.reward_scale)?;
        non_negative("init_tangent_range", self.init_tangent_range)?;
        positive("init_height_min", self.init_height_min)?;
        finite("init_height_max", self.init_height_max)?;
        if self.init_height_max < self.init_height_min {
            return Err(EnvError::invalid(
                "init_height_max",
                "must not be below init_height_min",
            ));
        }
        non_negative("init_tilt_range", self.init_tilt_range)?;
        if self.init_tilt_range >= std::f32::consts::FRAC_PI_2 {
            return Err(EnvError::invalid("init_tilt_range", "must be below pi/2"));
        }
        positive("max_spring_deflection", self.max_spring_deflection)?;
        positive("max_peg_distance", self.max_peg_distance)?;
        Ok(())
    }

    /// Control period (s).
    pub fn control_period(&self) -> f32 {
        self.time_step * self.physics_steps_per_control as f32
    }

    /// Distance from the wrist centroid to the peg's bottom-centre in the rest pose (su).
    pub fn wrist_to_peg_bottom(&self) -> f32 {
        self.wrist_half_height + self.spring_gap + 2.0 * self.gripper_half_height + self.peg_length
    }

    /// Distance from the wrist centroid to the gripper centroid in the rest pose (su).
    pub fn wrist_to_gripper(&self) -> f32 {
        self.wrist_half_height + self.spring_gap + self.gripper_half_height
    }

    /// Every constant as a JSON map (for `InstanceDescription::params`).
    pub fn to_params(&self) -> serde_json::Map<String, serde_json::Value> {
        match serde_json::to_value(self) {
            Ok(serde_json::Value::Object(map)) => map,
            // A struct of numbers always serialises to an object.
            _ => serde_json::Map::new(),
        }
    }

    /// Rebuilds a config from `InstanceDescription::params`; unknown or missing fields and
    /// wrong types are errors naming the problem. The result is validated.
    pub fn from_params(
        params: &serde_json::Map<String, serde_json::Value>,
    ) -> Result<Self, EnvError> {
        let config: SimConfig = serde_json::from_value(serde_json::Value::Object(params.clone()))
            .map_err(|e| EnvError::invalid("params", e.to_string()))?;
        config.validate()?;
        Ok(config)
    }
}
