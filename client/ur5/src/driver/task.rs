//! The task's rule on a scaled state: the reward of Eq. (6) and the ending the state
//! alone decides (inserted, or past a force or distance limit). `step` and the planner's
//! predicate both apply it; it changes with the task's definition, not with the link or
//! the clock of [`super::Ur5Env`].

use nalgebra::Vector3;

use super::STATE_DIM;
use crate::config::CellConfig;

/// The reward of Eq. (6), `r = −‖p̃_grp − p̃_rest‖² − ‖f̃‖²`, on a scaled state. The
/// state's positions are relative to the hole entry; the reward's are relative to the
/// rest point, the centre of the hole's bottom (`hole.depth` along its axis), so it
/// "reaches zero when the peg comes to rest in the hole" (paper §V-B) and insertion
/// raises it. (Relative to the entry, the best reward would be a peg hovering over the
/// hole, and inserting would lower it.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Reward {
    /// The rest point relative to the hole entry, in state units.
    pub rest: [f32; 3],
}

impl Reward {
    /// The reward of the cell described by `config`.
    pub fn of_config(config: &CellConfig) -> Reward {
        let h = &config.hole;
        let axis = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), h.phi)
            * Vector3::new(0.0, 0.0, -h.depth);
        let s = config.scaling.position;
        Reward {
            rest: [
                (axis.x / s) as f32,
                (axis.y / s) as f32,
                (axis.z / s) as f32,
            ],
        }
    }

    /// The reward of one scaled state.
    pub fn of_state(&self, s: &[f32]) -> f32 {
        let p: f32 = (0..3).map(|k| (s[k] - self.rest[k]).powi(2)).sum();
        let f: f32 = s[12..15].iter().map(|x| x * x).sum();
        -p - f
    }

    /// [`Reward::of_state`] of every row of `next_states` (row-major, [`STATE_DIM`] wide):
    /// `Ur5Env::reward_batch`, usable while the driver is borrowed.
    pub fn batch(&self, next_states: &[f32], out: &mut [f32]) {
        for (row, o) in next_states.chunks_exact(STATE_DIM).zip(out.iter_mut()) {
            *o = self.of_state(row);
        }
    }
}

/// How a (scaled) state ends an episode, judged from the state alone: the part of the
/// driver's rules the planner can apply to predicted states. (Robot and safety modes,
/// stale sensors and lost links are not in the state.)
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum StateEnding {
    Inserted,
    Unsafe,
}

/// `limit_scale` multiplies the force and distance limits (1 in `step`, 1 − the planner's
/// safety margin in the predicate).
pub(super) fn state_ending(
    config: &CellConfig,
    s: &[f32],
    limit_scale: f64,
) -> Option<StateEnding> {
    let (ps, fs) = (config.scaling.position, config.scaling.force);
    let h = config.hole.position;
    let p = [0, 1, 2].map(|k| f64::from(s[k]) * ps + h[k]);
    let force = (12..15)
        .map(|k| (f64::from(s[k]) * fs).powi(2))
        .sum::<f64>()
        .sqrt();
    let distance = (0..3).map(|k| (p[k] - h[k]).powi(2)).sum::<f64>().sqrt();
    // Written as "within", so that a non-finite (diverged) prediction is not within.
    let within = force <= config.limits.force_limit * limit_scale
        && distance <= config.limits.distance_limit * limit_scale;
    if !within {
        return Some(StateEnding::Unsafe);
    }
    let (depth, radial) = hole_coordinates(config, &p);
    if depth >= config.hole.insert_depth
        && radial <= config.hole.capture_radius
        && force < config.hole.success_force_max
    {
        return Some(StateEnding::Inserted);
    }
    None
}

/// Peg depth along the hole axis and radial offset from it (m).
pub(super) fn hole_coordinates(config: &CellConfig, p: &[f64; 3]) -> (f64, f64) {
    let h = &config.hole;
    let rh = nalgebra::Rotation3::from_axis_angle(&Vector3::y_axis(), h.phi);
    let q = rh.inverse() * (Vector3::from(*p) - Vector3::from(h.position));
    (-q.z, (q.x * q.x + q.y * q.y).sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state_at(p: [f32; 3], f: [f32; 3]) -> Vec<f32> {
        let mut s = vec![0.0; STATE_DIM];
        s[0..3].copy_from_slice(&p);
        s[12..15].copy_from_slice(&f);
        s
    }

    #[test]
    fn the_reward_is_zero_at_rest_in_the_hole_and_lower_at_the_entry() {
        let mut config = CellConfig::from_toml(
            "[controller]\nhost = \"127.0.0.1\"\n[hole]\nposition = [0.0, 0.0, 0.0]\nphi = 0.0\n",
        )
        .unwrap();
        let r = Reward::of_config(&config);
        // depth 10 mm = 1 unit straight down.
        assert_eq!(r.rest, [0.0, 0.0, -1.0]);
        assert_eq!(r.of_state(&state_at([0.0, 0.0, -1.0], [0.0; 3])), 0.0);
        assert_eq!(r.of_state(&state_at([0.0, 0.0, 0.0], [0.0; 3])), -1.0);
        assert_eq!(
            r.of_state(&state_at([0.0, 0.0, -1.0], [0.0, 0.0, 2.0])),
            -4.0
        );
        // A tilted hole: the bottom lies along the tilted axis.
        config.hole.phi = 0.5;
        let r = Reward::of_config(&config);
        assert!((r.rest[0] + 0.5f32.sin()).abs() < 1e-6, "{:?}", r.rest);
        assert!((r.rest[2] + 0.5f32.cos()).abs() < 1e-6, "{:?}", r.rest);
        let mut out = [0.0; 2];
        let rows = [state_at(r.rest, [0.0; 3]), state_at([0.0; 3], [0.0; 3])].concat();
        r.batch(&rows, &mut out);
        assert_eq!(out[0], 0.0);
        assert!((out[1] + 1.0).abs() < 1e-6);
    }
}
