//! A simple compliant-peg contact model for the emulator: the arm tip carries a gripper on a
//! spring (the compliant wrist); the peg meets a planar surface with a round hole whose
//! axis is tilted by φ about the base Y axis. Contact is a stiff penalty spring; the wrist
//! spring and the contact spring settle quasi-statically each tick (the wrist is far
//! faster than the 125 Hz control loop), so the model is stable at any tick length.

use nalgebra::{Rotation3, Vector3};
use serde::{Deserialize, Serialize};

/// Parameters of the peg model (SI units).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PegModel {
    /// Hole entry centre in the base frame (m).
    pub hole_position: [f64; 3],
    /// Hole axis tilt about the base Y axis (rad).
    pub hole_phi: f64,
    /// Hole depth (m); the paper's hole is 10 mm deep.
    pub hole_depth: f64,
    /// Radial offset at which the peg still enters (chamfer plus wrist compliance, m).
    pub capture_radius: f64,
    /// Wrist spring, axial (N/m).
    pub wrist_axial_stiffness: f64,
    /// Wrist spring, lateral (N/m).
    pub wrist_lateral_stiffness: f64,
    /// Contact penalty stiffness (N/m).
    pub contact_stiffness: f64,
    /// Coulomb friction on the surface.
    pub friction: f64,
    /// Lever from the wrist spring to the peg tip, turns lateral deflection into tilt (m).
    pub wrist_lever: f64,
}

impl Default for PegModel {
    fn default() -> Self {
        Self {
            hole_position: [-0.1, -0.45, 0.05],
            hole_phi: 0.0,
            hole_depth: 0.010,
            capture_radius: 0.001,
            wrist_axial_stiffness: 2000.0,
            wrist_lateral_stiffness: 800.0,
            contact_stiffness: 50_000.0,
            friction: 0.3,
            wrist_lever: 0.06,
        }
    }
}

/// The settled contact state for one arm-tip position.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Contact {
    /// Peg tip in the base frame (m).
    pub peg_position: Vector3<f64>,
    /// Gripper tilt from the wrist's lateral deflection (base-frame rotation).
    pub gripper_tilt: Rotation3<f64>,
    /// Force the surface exerts on the peg, base frame (N); the wrist sensor reads it.
    pub force: Vector3<f64>,
    /// The peg touches the surface or the hole walls.
    pub touching: bool,
    /// Peg depth below the hole entry along the hole axis (m, positive inside).
    pub depth: f64,
    /// Radial offset of the peg from the hole axis (m).
    pub radial: f64,
    /// The peg is in the hole (entered while aligned and not yet pulled out).
    pub inside: bool,
}

impl PegModel {
    /// Rotation from hole frame to base frame.
    pub fn hole_rotation(&self) -> Rotation3<f64> {
        Rotation3::from_axis_angle(&Vector3::y_axis(), self.hole_phi)
    }

    /// Settles the wrist for an arm tip at `tip` moving at `tip_velocity`; `was_inside` is
    /// the previous tick's [`Contact::inside`] (the walls only hold a peg that entered).
    pub fn settle(
        &self,
        tip: &Vector3<f64>,
        tip_velocity: &Vector3<f64>,
        was_inside: bool,
    ) -> Contact {
        let rh = self.hole_rotation();
        let hole = Vector3::from(self.hole_position);
        // Nominal tip (undeflected wrist) in the hole frame.
        let q = rh.inverse() * (tip - hole);
        let radial_nominal = (q.x * q.x + q.y * q.y).sqrt();
        let ks = self.contact_stiffness;
        let (ka, kl) = (self.wrist_axial_stiffness, self.wrist_lateral_stiffness);
        let mut deflection = Vector3::zeros();
        let mut force = Vector3::zeros();
        let mut touching = false;

        // Axial: the floor is the hole bottom when aligned, else the surface.
        let aligned = radial_nominal <= self.capture_radius;
        let inside = q.z < 0.0 && (was_inside || aligned);
        let floor = if aligned || inside {
            -self.hole_depth
        } else {
            0.0
        };
        if q.z < floor {
            let pen0 = floor - q.z;
            let dz = pen0 * ks / (ks + ka);
            deflection.z = dz;
            force.z = ka * dz;
            touching = true;
        }
        // Lateral: inside the hole the wall holds the peg within the capture radius.
        if inside && radial_nominal > self.capture_radius {
            let over = radial_nominal - self.capture_radius;
            let d = over * ks / (ks + kl);
            let dir = Vector3::new(q.x, q.y, 0.0) / radial_nominal;
            deflection -= dir * d;
            force -= dir * (kl * d);
            touching = true;
        }
        // Friction while pressed on a surface: the wrist bends against the lateral motion,
        // at most until the spring force equals μ·N.
        if force.z > 0.0 {
            let vl = rh.inverse() * tip_velocity;
            let vlat = Vector3::new(vl.x, vl.y, 0.0);
            let speed = vlat.norm();
            if speed > 1e-6 {
                let f = self.friction * force.z;
                deflection -= vlat / speed * (f / kl);
                force -= vlat / speed * f;
            }
        }
        let peg_local = q + deflection;
        let tilt_local = Vector3::new(-deflection.y, deflection.x, 0.0) / self.wrist_lever;
        Contact {
            peg_position: hole + rh * peg_local,
            gripper_tilt: Rotation3::new(rh * tilt_local),
            force: rh * force,
            touching,
            depth: -peg_local.z,
            radial: (peg_local.x * peg_local.x + peg_local.y * peg_local.y).sqrt(),
            inside,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> PegModel {
        PegModel {
            hole_position: [0.0, 0.0, 0.0],
            ..PegModel::default()
        }
    }

    #[test]
    fn free_space_has_no_force() {
        let c = model().settle(&Vector3::new(0.01, 0.0, 0.02), &Vector3::zeros(), false);
        assert_eq!(c.force, Vector3::zeros());
        assert!(!c.touching);
        assert!((c.peg_position - Vector3::new(0.01, 0.0, 0.02)).norm() < 1e-12);
    }

    #[test]
    fn pressing_on_the_surface_gives_a_spring_force() {
        let m = model();
        // Tip 2 mm below the surface, away from the hole.
        let c = m.settle(&Vector3::new(0.01, 0.0, -0.002), &Vector3::zeros(), false);
        let expected = 0.002 * m.contact_stiffness * m.wrist_axial_stiffness
            / (m.contact_stiffness + m.wrist_axial_stiffness);
        assert!((c.force.z - expected).abs() < 1e-9, "{:?}", c.force);
        assert!(c.touching);
        assert!(c.peg_position.z > -0.002 && c.peg_position.z < 0.0);
    }

    #[test]
    fn aligned_peg_enters_the_hole() {
        let c = model().settle(&Vector3::new(0.0005, 0.0, -0.009), &Vector3::zeros(), false);
        assert_eq!(c.force, Vector3::zeros());
        assert!((c.depth - 0.009).abs() < 1e-12);
    }

    #[test]
    fn walls_hold_a_peg_that_entered() {
        let m = model();
        let inside = m.settle(&Vector3::new(0.0, 0.0, -0.005), &Vector3::zeros(), false);
        assert!(inside.inside);
        // Pushed sideways past the capture radius: the wall pushes back toward the axis.
        let c = m.settle(&Vector3::new(0.003, 0.0, -0.005), &Vector3::zeros(), true);
        assert!(c.inside && c.force.x < 0.0, "{c:?}");
        // The same tip position without having entered is a press on the surface.
        let c = m.settle(&Vector3::new(0.003, 0.0, -0.005), &Vector3::zeros(), false);
        assert!(!c.inside && c.force.z > 0.0 && c.force.x == 0.0, "{c:?}");
    }

    #[test]
    fn tilted_hole_pushes_along_its_axis() {
        let m = PegModel {
            hole_phi: 0.3,
            ..model()
        };
        let axis = m.hole_rotation() * Vector3::z();
        let tip = axis * -0.001 + m.hole_rotation() * Vector3::new(0.01, 0.0, 0.0);
        let c = m.settle(&tip, &Vector3::zeros(), false);
        assert!((c.force.normalize() - axis).norm() < 1e-9, "{:?}", c.force);
    }

    #[test]
    fn sliding_on_the_surface_meets_friction() {
        let m = model();
        let c = m.settle(
            &Vector3::new(0.01, 0.0, -0.002),
            &Vector3::new(0.005, 0.0, 0.0),
            false,
        );
        assert!(c.force.x < 0.0);
        assert!((c.force.x.abs() - m.friction * c.force.z).abs() < 1e-9);
    }
}
